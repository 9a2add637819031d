"""End to end on a real labels MCAP: the KITTI sample labelled with bevmod_label, then its flow cached."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from bevmod_core.errors import InputError, StaleArtifactError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.grid import BEVGrid
from bevmod_core.labels import LabelsReader
from bevmod_flow import FlowConfig, compute_flow, flow_cache
from bevmod_label import LabelConfig, label_kitti

DRIVE = "2011_09_26_drive_0001_sync"


@pytest.fixture(scope="module")
def labels(kitti_sample, tmp_path_factory):
    """The sample's labels MCAP: 108 frames, of which 0-5 have images (497x150)."""
    path = tmp_path_factory.mktemp("labels") / "labels.mcap"
    label_kitti(kitti_sample, path)
    return path


def test_flow_of_every_frame_with_a_predecessor(labels, tmp_path):
    out = tmp_path / "flow.h5"
    summary = flow_cache(labels, out, workers=2)
    assert (summary.frames, summary.computed, summary.drives) == (5, 5, 1)
    with LabelsReader(labels) as reader, FlowCacheReader(out) as cache:
        assert cache.labels_artifact_id == reader.artifact_id
        assert cache.frames() == [(DRIVE, frame) for frame in range(1, 6)]
        assert cache.image_size(DRIVE) == (497, 150)
        expected = compute_flow(reader.image(DRIVE, 3), reader.image(DRIVE, 4)).astype(np.float16)
        np.testing.assert_array_equal(cache.flow(DRIVE, 4), expected.astype(np.float32))
        assert np.abs(cache.flow(DRIVE, 4)).max() > 1  # a driving scene: the flow is not zero
    assert flow_cache(labels, out).computed == 0


def test_a_cache_made_from_other_labels_is_refused(labels, kitti_sample, tmp_path):
    out = tmp_path / "flow.h5"
    flow_cache(labels, out, FlowConfig(scale=0.5))
    other = tmp_path / "other.mcap"
    label_kitti(kitti_sample, other, LabelConfig(grid=BEVGrid(cell=0.5)))
    with pytest.raises(StaleArtifactError, match="computed from other labels"):
        flow_cache(other, out, FlowConfig(scale=0.5))


def test_labels_without_camera_frames_are_refused(kitti_sample, tmp_path):
    root = tmp_path / "kitti"
    shutil.copytree(kitti_sample, root, ignore=shutil.ignore_patterns("image_02"))
    label_kitti(root, tmp_path / "no_images.mcap")
    with pytest.raises(InputError, match=r"no_images.mcap: .*has no camera frames"):
        flow_cache(tmp_path / "no_images.mcap", tmp_path / "flow.h5")
    with pytest.raises(InputError, match="labels MCAP does not exist"):
        flow_cache(tmp_path / "missing.mcap", tmp_path / "flow.h5")
    assert not (tmp_path / "flow.h5").exists() and not (tmp_path / "flow.h5.parts").exists()
