"""Samples, the split by drive, refused pairs, and one sample's tensors with and without the flip."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from train_inputs import DRIVES, labelled, small_config

from bevmod_core.errors import ConfigError, StaleArtifactError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.kitti import OBJECT_TYPES
from bevmod_core.kitti.calib import scale_projection
from bevmod_core.labels import BevLabels, LabelsReader
from bevmod_core.progress import NullProgress
from bevmod_core.samples import Sample, check_pair, usable_samples
from bevmod_label import LabelConfig
from bevmod_model.inputs import network_inputs
from bevmod_train.data import FrameDataset, check_front_view_classes, prepare, split_drives, target_classes
from bevmod_train.transforms import flipped_projection


@pytest.fixture
def readers(three_drives):
    with LabelsReader(three_drives.labels) as labels, FlowCacheReader(three_drives.flow) as flow:
        yield labels, flow


def test_samples_are_imaged_frames_with_an_imaged_predecessor_and_flow(readers):
    samples = usable_samples(*readers)
    assert samples == [Sample(d, f) for d in DRIVES for f in range(1, 6)]


def test_split_by_drive_glob_and_default():
    drives = list(DRIVES)
    assert split_drives(drives, small_config(val_drives=("*_0002_sync",))) == ([DRIVES[0], DRIVES[2]], [DRIVES[1]])
    assert split_drives(drives, small_config(val_drives=())) == (list(DRIVES[:2]), [DRIVES[2]])  # the last drive


def test_split_file(tmp_path):
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"train": ["*_0001_sync"], "val": ["*_0003_sync"]}))
    assert split_drives(list(DRIVES), small_config(val_drives=(), split_file=str(split))) == ([DRIVES[0]], [DRIVES[2]])
    split.write_text(json.dumps({"train": ["*"], "val": ["*_0003_sync"]}))
    with pytest.raises(ConfigError, match="in both"):
        split_drives(list(DRIVES), small_config(val_drives=(), split_file=str(split)))


@pytest.mark.parametrize(
    ("val_drives", "message"),
    [(("*",), "training split is empty"), (("*_0009_sync",), "matches no drive")],
)
def test_split_refusals(val_drives, message):
    with pytest.raises(ConfigError, match=message):
        split_drives(list(DRIVES), small_config(val_drives=val_drives))


def test_one_drive_cannot_be_split():
    with pytest.raises(ConfigError, match="training split is empty"):
        split_drives([DRIVES[0]], small_config(val_drives=()))


def test_flow_of_other_labels_is_refused(readers, kitti_sample, tmp_path):
    other = labelled(kitti_sample, tmp_path, DRIVES[:1])
    labels, _ = readers
    with FlowCacheReader(other.flow) as foreign, pytest.raises(StaleArtifactError, match="computed from labels"):
        check_pair(labels, foreign)


def test_front_head_on_vehicles_needs_vehicle_only_labels(readers):
    labels, _ = readers
    with pytest.raises(ConfigError, match="front-view labels mark every labelled class"):
        check_front_view_classes(labels, small_config("front", classes="vehicles"))
    check_front_view_classes(labels, small_config("front", classes="all"))


def frames(readers, config, augment=False) -> FrameDataset:
    labels, flow = readers
    return FrameDataset(
        prepare(labels, flow, usable_samples(labels, flow), config, NullProgress(), "test"), config, augment
    )


def test_sample_tensors(readers):
    labels, flow = readers
    config = small_config()
    dataset = frames(readers, config)
    item = dataset[3]
    assert item["rgb"].shape == (3, 48, 128) and item["motion"].shape == (2, 48, 128)
    assert item["target"].shape == (2, 50, 50) and item["target"].dtype == torch.float32
    camera = labels.camera(DRIVES[0])
    expected_P = scale_projection(camera.P, (camera.width, camera.height), (128, 48))
    np.testing.assert_allclose(item["P"].numpy(), expected_P, rtol=1e-6)
    # Made once by the model package's input contract, kept in float16: within its rounding of that.
    sample = dataset.prepared.samples[3]
    contract = network_inputs(config.model, labels.image(sample.drive, sample.frame), camera.P,
                              flow=flow.flow(sample.drive, sample.frame))  # fmt: skip
    torch.testing.assert_close(item["rgb"], contract["rgb"], rtol=2e-3, atol=2e-3)
    torch.testing.assert_close(item["motion"], contract["motion"], rtol=2e-3, atol=1e-4)
    assert item["depth"].shape == (48, 128) and not item["depth"].any()  # the real sample has no Velodyne scans


def test_vehicle_classes_are_car_van_truck():
    car, pedestrian, van = (1 + OBJECT_TYPES.index(name) for name in ("Car", "Pedestrian", "Van"))
    bev = BevLabels(
        moving=np.array([[True, True, False]]),
        static=np.array([[False, False, True]]),
        class_id=np.array([[car, pedestrian, van]], dtype=np.uint8),
    )
    moving, static = bev.of_classes(target_classes(small_config(classes="vehicles")))
    assert moving.tolist() == [[True, False, False]] and static.tolist() == [[False, False, True]]
    moving, static = bev.of_classes(target_classes(small_config(classes="all")))
    assert moving.tolist() == [[True, True, False]] and static.tolist() == [[False, False, True]]


def test_targets_hold_the_moving_and_the_parked_cars(readers):
    moving, static = frames(readers, small_config())[0]["target"].bool()
    assert moving.shape == (50, 50) and 4 <= moving.sum() <= 10  # a 4.3 x 1.7 m car on 1 m cells
    assert static.sum() > moving.sum()
    assert not (moving & static).any()


def test_flipped_sample_mirrors_target_and_flow_and_keeps_the_camera(readers):
    labels, _ = readers
    plain = frames(readers, small_config(jitter=0.0))
    flipped = frames(readers, small_config(jitter=0.0, flip_probability=1.0), augment=True)
    a, b = plain[2], flipped[(0, 2)]
    torch.testing.assert_close(b["target"], a["target"].flip(-1))
    camera = labels.camera(plain.prepared.samples[2].drive)
    P_flipped = scale_projection(flipped_projection(camera.P), (camera.width, camera.height), (128, 48))
    np.testing.assert_allclose(b["P"].numpy(), P_flipped, rtol=1e-5)
    # The same camera but for its few-millimetre rectification offset, mirrored with the world.
    np.testing.assert_allclose(b["P"][:, :3], a["P"][:, :3])
    assert abs(b["P"][0, 3] - a["P"][0, 3]) < 0.5
    # The image and the flow mirrored about the principal point (cx = 51.2 of 128 here), not the centre.
    cx = a["P"][0, 2].item()
    cols = np.arange(20, 80)
    mirrored = 2 * cx - cols
    lower = np.floor(mirrored).astype(int)
    share = torch.from_numpy(mirrored - lower).float()
    expected = a["rgb"][:, :, lower] * (1 - share) + a["rgb"][:, :, lower + 1] * share  # bilinear between columns
    torch.testing.assert_close(b["rgb"][:, :, cols], expected, rtol=1e-3, atol=1e-3)
    assert (b["motion"][0, :, cols] * a["motion"][0, :, np.round(mirrored).astype(int)]).mean() < 0  # u's sign


def test_class_weights_weigh_the_cells_of_their_class_and_flip_with_the_target(readers):
    plain = frames(readers, small_config(jitter=0.0))
    assert "cell_weight" not in plain[0]
    weighted = frames(readers, small_config(jitter=0.0, class_weights={"Car": 3.0}))
    flipped = frames(readers, small_config(jitter=0.0, class_weights={"Car": 3.0}, flip_probability=1.0), augment=True)
    item = weighted[0]
    cars = item["target"].bool().any(dim=0)  # the sample's vehicles are all cars
    assert cars.sum() > 4 and set(item["cell_weight"][cars].tolist()) == {3.0}
    assert set(item["cell_weight"][~cars].tolist()) == {1.0}
    torch.testing.assert_close(flipped[(0, 0)]["cell_weight"], item["cell_weight"].flip(-1))


def test_augmentation_depends_on_seed_epoch_and_index_only(readers):
    dataset = frames(readers, small_config(), augment=True)
    first, again = dataset[(1, 4)], dataset[(1, 4)]
    torch.testing.assert_close(first["rgb"], again["rgb"], rtol=0, atol=0)
    assert not torch.equal(first["rgb"], dataset[(2, 4)]["rgb"])


def test_label_config_with_vehicles_only_admits_the_front_head_on_vehicles(kitti_sample, tmp_path):
    vehicles_only = labelled(kitti_sample, tmp_path, DRIVES[:1], LabelConfig(classes=("Car", "Van", "Truck")))
    with LabelsReader(vehicles_only.labels) as labels:
        check_front_view_classes(labels, small_config("front", classes="vehicles"))
