"""End to end on labels MCAPs made by bevmod_label: of the real KITTI sample, and of synthetic drives whose
ground-truth flow `bevmod_synth` writes."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from bevmod_core.errors import InputError, StaleArtifactError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.grid import BEVGrid
from bevmod_core.labels import LabelsReader
from bevmod_flow import FlowConfig, compute_flow, endpoint_error, flow_cache, read_flo
from bevmod_label import LabelConfig, label_kitti
from bevmod_synth import SynthConfig, generate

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


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """Two synthetic drives of 6 frames at 310x94 with ground-truth flow, and their labels MCAP."""
    folder = tmp_path_factory.mktemp("synthetic")
    config = SynthConfig(drives=2, frames=6, image_size=(310, 94), write_velodyne=False, write_flow=True)
    drives = generate(folder / "kitti", config).drives
    label_kitti(folder / "kitti", folder / "labels.mcap")
    return drives, folder / "labels.mcap"


def test_synthetic_drives_get_flow_close_to_their_ground_truth(synthetic, tmp_path):
    drives, labels = synthetic
    summary = flow_cache(labels, tmp_path / "flow.h5", workers=2)
    assert (summary.drives, summary.frames, summary.computed) == (2, 10, 10)
    with FlowCacheReader(tmp_path / "flow.h5") as cache:
        for drive in drives:
            for frame in range(1, 6):
                truth = read_flo(drive.path / "flow" / f"{frame:010d}.flo")
                valid = cv2.imread(str(drive.path / "flow" / f"{frame:010d}_valid.png"), cv2.IMREAD_GRAYSCALE) > 0
                truth[~valid] = np.nan
                # DIS measures 0.9-2.1 px here, zero flow 4-8 px.
                assert endpoint_error(cache.flow(drive.name, frame), truth) < 0.5 * endpoint_error(
                    np.zeros_like(truth), truth
                )
    assert flow_cache(labels, tmp_path / "flow.h5", workers=2).computed == 0
