"""Flip averaging: the mirror about the principal point, the camera it implies, and the averaged predictor."""

from __future__ import annotations

import pytest
import torch

from bevmod_core.errors import ConfigError
from bevmod_core.grid import BEVGrid
from bevmod_model import Checkpoint, Predictor, TrainingRecord, build_model
from bevmod_model.mirror import mirror_image, mirrored_inputs, mirrored_projection, unmirror

from .helpers import KITTI_P, light_config, projection
from .test_export import checkpoint_of


def test_a_mirrored_world_point_lands_at_the_mirrored_pixel_of_the_real_camera():
    P = torch.from_numpy(KITTI_P).double()[None]
    mirrored = mirrored_projection(P)[0]
    cx = P[0, 0, 2] / P[0, 2, 2]
    g = torch.Generator().manual_seed(0)
    points = torch.stack(
        [
            torch.rand(50, generator=g) * 40 - 20,
            torch.rand(50, generator=g) * 3 - 1,
            torch.rand(50, generator=g) * 60 + 5,
        ]
    )
    homogeneous = torch.cat([points, torch.ones(1, 50, dtype=points.dtype)]).double()
    seen = P[0] @ homogeneous
    u, v = seen[0] / seen[2], seen[1] / seen[2]
    world_mirrored = homogeneous * torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=torch.float64)[:, None]
    seen_mirrored = mirrored @ world_mirrored
    assert torch.allclose(seen_mirrored[0] / seen_mirrored[2], 2 * cx - u, atol=1e-9)
    assert torch.allclose(seen_mirrored[1] / seen_mirrored[2], v, atol=1e-9)


def test_the_camera_mirrored_twice_is_the_camera():
    P = projection((128, 64), batch=2).double()
    assert torch.allclose(mirrored_projection(mirrored_projection(P)), P, atol=1e-12)


def test_an_image_mirrors_about_the_principal_point_with_zeros_from_beyond_the_frame():
    width = 16
    x = torch.arange(width, dtype=torch.float32).expand(1, 2, 3, width) + 1.0  # column u holds u + 1
    P = torch.zeros(1, 3, 4)
    P[0, 0, 2], P[0, 2, 2] = 10.0, 1.0  # cx = 10: column u shows column 20 - u
    mirrored = mirror_image(x, P)[0, 0, 0]
    expected = torch.tensor([0.0 if 20 - u >= width else 20 - u + 1.0 for u in range(width)])
    assert torch.allclose(mirrored, expected, atol=1e-5)


def test_flow_mirrors_with_its_u_negated_and_a_bev_map_about_x_0():
    P = projection((8, 4))
    P[0, 0, 2] = 3.5 * P[0, 2, 2]  # cx at the frame's centre: the mirror is an exact flip
    flow = torch.randn(1, 2, 4, 8)
    out = mirrored_inputs({"rgb": torch.zeros(1, 3, 4, 8), "motion": flow, "P": P}, "flow")
    assert torch.allclose(out["motion"][:, 0], -flow[:, 0].flip(-1), atol=1e-5)
    assert torch.allclose(out["motion"][:, 1], flow[:, 1].flip(-1), atol=1e-5)
    bev = torch.randn(1, 2, 5, 6)
    assert torch.equal(unmirror(bev, P, "bev"), bev.flip(-1))


@pytest.mark.parametrize("variant", ["flow", "rgb_prev", "front", "lift"])
def test_the_flip_averaged_output_of_a_mirrored_frame_is_the_mirrored_output_of_the_frame(variant):
    """With cx at the frame's centre the mirror loses nothing, so averaging makes any network mirror-symmetric."""
    checkpoint = checkpoint_of(variant)
    config = checkpoint.config
    width, height = config.input_size
    P = projection(config.input_size)
    P[0, 0, 2] = (width - 1) / 2 * P[0, 2, 2]
    g = torch.Generator().manual_seed(1)
    batch = {"rgb": torch.randn(1, 3, height, width, generator=g), "P": P}
    if config.motion != "none":
        batch["motion"] = torch.randn(1, 2 if config.motion == "flow" else 3, height, width, generator=g)
    predictor = Predictor(checkpoint, "cpu", flip_average=True)
    plain = Predictor(checkpoint, "cpu").network(batch)
    averaged = predictor.network(batch)
    of_mirror = predictor.network(mirrored_inputs(batch, config.motion))
    assert torch.allclose(of_mirror, unmirror(averaged, P, config.head), atol=1e-4)
    assert not torch.allclose(averaged, plain, atol=1e-3)  # the random network is not symmetric by itself


def test_flip_averaging_refuses_a_grid_that_is_not_symmetric_about_the_camera():
    config = light_config(grid=BEVGrid(x_min=-4.0, x_max=6.0, z_min=0.0, z_max=25.0, cell=0.5))
    checkpoint = Checkpoint(build_model(config), config, TrainingRecord(), "test")
    with pytest.raises(ConfigError, match="mirrors the BEV grid about x = 0"):
        Predictor(checkpoint, "cpu", flip_average=True)
    Predictor(checkpoint, "cpu")  # without it the grid is fine


def test_a_predictor_flip_averages_where_the_checkpoint_chose_it_each_setting_at_its_own_threshold():
    plain = checkpoint_of("lift")
    record = TrainingRecord(variant="lift", threshold=0.7, flip_average=True, threshold_other_flip=0.6)
    chose = Checkpoint(plain.model, plain.config, record, "test")
    batch = {"rgb": torch.randn(1, 3, *plain.config.input_size[::-1]), "P": projection(plain.config.input_size)}
    batch["motion"] = torch.randn(1, 2, *plain.config.input_size[::-1])
    default = Predictor(chose, "cpu")
    assert (default.flip_average, default.threshold) == (True, 0.7)
    assert torch.equal(default.network(batch), Predictor(plain, "cpu", flip_average=True).network(batch))
    without = Predictor(chose, "cpu", flip_average=False)
    assert (without.flip_average, without.threshold) == (False, 0.6)
    assert torch.equal(without.network(batch), Predictor(plain, "cpu").network(batch))
    assert Predictor(chose, "cpu", threshold=0.3, flip_average=False).threshold == 0.3  # a given threshold wins
    # a checkpoint that measured only one setting decides the other at the threshold it has
    only = Checkpoint(plain.model, plain.config, TrainingRecord(threshold=0.55), "test")
    assert Predictor(only, "cpu", flip_average=True).threshold == 0.55
    assert TrainingRecord.from_dict(record.to_dict()) == record
    with pytest.raises(ConfigError, match=r"decision threshold 1.2 is not in \(0, 1\)"):
        TrainingRecord(threshold_other_flip=1.2)
