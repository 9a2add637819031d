"""The .flo format and the end-point error, on the real Middlebury file and on broken ones."""

from __future__ import annotations

import numpy as np
import pytest

from bevmod_core.errors import InputError
from bevmod_flow import endpoint_error, read_flo, write_flo


def test_reads_the_real_ground_truth(flow_sample):
    truth = read_flo(flow_sample / "other-gt-flow/RubberWhale/flow10.flo")
    assert truth.shape == (388, 584, 2) and truth.dtype == np.float32
    unknown = (np.abs(truth) > 1e9).any(axis=-1)
    assert 0 < unknown.mean() < 0.5  # RubberWhale leaves occluded pixels unknown
    assert np.abs(truth[~unknown]).max() < 10


def test_write_then_read_is_exact(tmp_path):
    flow = np.random.default_rng(0).normal(size=(5, 7, 2)).astype(np.float32)
    write_flo(tmp_path / "x.flo", flow)
    np.testing.assert_array_equal(read_flo(tmp_path / "x.flo"), flow)


def test_broken_files_are_input_errors(tmp_path):
    write_flo(tmp_path / "x.flo", np.zeros((4, 4, 2), np.float32))
    raw = (tmp_path / "x.flo").read_bytes()
    (tmp_path / "short.flo").write_bytes(raw[:-8])
    (tmp_path / "magic.flo").write_bytes(b"XXXX" + raw[4:])
    for name in ("short.flo", "magic.flo"):
        with pytest.raises(InputError, match=name):
            read_flo(tmp_path / name)


def test_endpoint_error_skips_unknown_pixels():
    truth = np.zeros((2, 2, 2), np.float32)
    truth[0, 0] = [1e10, 0]
    truth[0, 1] = [np.nan, np.nan]
    flow = np.zeros_like(truth)
    flow[1, 0] = [3, 4]
    assert endpoint_error(flow, truth) == pytest.approx(2.5)  # (5 + 0) / 2 known pixels
    with pytest.raises(ValueError, match="no known"):
        endpoint_error(flow, np.full_like(truth, 2e9))
