import json

import numpy as np
import pytest
import torch

from bevmod_core.errors import ConfigError
from bevmod_core.grid import BEVGrid
from bevmod_model import ModelConfig, build_model
from bevmod_model.views import FlatGroundIPM, LiftSplat, bev_grid_at_stride, projection_at_stride

from .helpers import KITTI_P, inputs, light_config, projection

BEV_VIEWS = [("bev", "learned"), ("bev", "ipm"), ("bev", "lift")]
HEADS = [*BEV_VIEWS, ("front", "none")]
VARIANTS = [(motion, head, view) for motion in ("flow", "rgb_prev", "none") for head, view in HEADS]


@pytest.mark.parametrize(("motion", "head", "view"), VARIANTS)
def test_every_variant_gives_two_logits_on_its_output_grid(motion, head, view):
    config = light_config(motion=motion, head=head, view_transform=view, input_size=(125, 61))
    logits = build_model(config)(*inputs(config))
    expected = (2, 2, 50, 24) if head == "bev" else (2, 2, 61, 125)
    assert logits.shape == expected
    assert torch.isfinite(logits).all()


@pytest.mark.parametrize("size", [(832, 256), (1242, 375)])
@pytest.mark.parametrize(("head", "view"), HEADS)
def test_kitti_frame_sizes_decode_to_the_default_grid_or_the_frame(size, head, view):
    config = light_config(head=head, view_transform=view, input_size=size, grid=BEVGrid())
    with torch.no_grad():
        logits = build_model(config).eval()(*inputs(config, batch=1))
    assert logits.shape == ((1, 2, 200, 200) if head == "bev" else (1, 2, size[1], size[0]))


@pytest.mark.parametrize(("head", "view"), HEADS)
def test_gradients_reach_both_encoders(head, view):
    config = light_config(head=head, view_transform=view)
    model = build_model(config)
    model(*inputs(config)).square().mean().backward()
    for encoder in (model.rgb_encoder, model.motion_encoder):
        assert encoder.conv1.weight.grad.abs().sum() > 0
        assert encoder.layer4[1].conv2.weight.grad.abs().sum() > 0


@pytest.mark.parametrize(("head", "view"), HEADS)
def test_bf16_autocast_and_channels_last_agree_with_fp32(head, view):
    # The GPU benchmark's path; here on the CPU, as this machine has no GPU.
    config = light_config(head=head, view_transform=view)
    model = build_model(config).eval()
    batch = inputs(config)
    with torch.inference_mode():
        reference = model(*batch)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            fast = model.to(memory_format=torch.channels_last)(*batch)
    assert fast.dtype == torch.bfloat16
    assert (fast.float() - reference).abs().max() < 0.05 * reference.abs().max()


def test_lift_learns_its_depth_distributions():
    config = light_config(view_transform="lift")
    model = build_model(config)
    model(*inputs(config)).square().mean().backward()
    depth_net = model.view_transform.depth_net
    assert all(layer.weight.grad.abs().sum() > 0 for layer in (depth_net.conv1, depth_net.conv2, depth_net.logits))


def test_lift_returns_its_depth_logits_at_a_quarter_of_the_input():
    config = light_config(view_transform="lift")
    logits, depth = build_model(config)(*inputs(config), with_depth=True)
    width, height = config.input_size
    assert depth.shape == (logits.shape[0], config.lift_depth_bins, height // 4, width // 4)
    other = light_config()
    assert build_model(other)(*inputs(other), with_depth=True)[1] is None  # the other views have no depth


@pytest.mark.parametrize(("view", "uses_P"), [("learned", False), ("ipm", True), ("lift", True)])
def test_only_the_geometric_views_depend_on_the_calibration(view, uses_P):
    config = light_config(view_transform=view)
    model = build_model(config).eval()
    rgb, motion, P = inputs(config, batch=1)
    other_P = projection((100, 50))  # another focal length and centre
    with torch.no_grad():
        changed = not torch.equal(model(rgb, motion, P), model(rgb, motion, other_P))
    assert changed == uses_P


def test_bev_grid_at_a_stride_nests_the_grid_cells_from_the_far_left_corner():
    coarse = bev_grid_at_stride(BEVGrid(), 32)
    assert coarse.shape == (7, 7)
    assert (coarse.x_min, coarse.z_max, coarse.cell) == (-25.0, 50.0, 8.0)
    assert (coarse.x_max, coarse.z_min) == (31.0, -6.0)  # the excess, cropped by the decoder, is near and right


def test_inputs_that_do_not_fit_the_network_are_refused_with_what_was_expected():
    model = build_model(light_config(view_transform="ipm"))
    rgb, motion, P = inputs(model.config)
    with pytest.raises(ValueError, match=r"rgb must be \(B, 3, 64, 128\)"):
        model(rgb[..., :100], motion, P)
    with pytest.raises(ValueError, match="motion 'flow' must be"):
        model(rgb, None, P)
    with pytest.raises(ValueError, match="needs P"):
        model(rgb, motion, None)
    none = build_model(light_config(motion="none"))
    with pytest.raises(ValueError, match="no motion input"):
        none(rgb, motion)


def test_config_survives_json_and_lists_become_tuples():
    config = ModelConfig(motion="rgb_prev", view_transform="lift", input_size=(640, 192), grid=BEVGrid(cell=0.5))
    again = ModelConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert again == config
    assert isinstance(again.input_size, tuple)
    assert ModelConfig(input_size=[832, 256]) == ModelConfig()


@pytest.mark.parametrize(
    "changes",
    [
        {"motion": "depth"},
        {"head": "side"},
        {"head": "front"},  # the front head takes no view transform
        {"view_transform": "none"},
        {"input_size": (16, 16)},
        {"camera_height": 0.0},
        {"decoder_widths": (8, 8)},
        {"lift_depth_bins": 1},
        {"lift_pooling": "max"},
    ],
)
def test_invalid_configs_are_config_errors(changes):
    with pytest.raises(ConfigError):
        ModelConfig(**changes)


def test_unknown_config_keys_are_refused():
    with pytest.raises(ConfigError, match="unknown model configuration keys"):
        ModelConfig.from_dict({**ModelConfig().to_dict(), "dropout": 0.1})


def test_ipm_view_samples_a_map_at_its_stride_where_the_full_size_P_projects_each_cell():
    # Maps whose channels hold the input pixel each of their pixels is centred on: stride * j.
    grids = [bev_grid_at_stride(BEVGrid(), stride) for stride in (2, 4, 8, 16, 32)]
    maps = []
    for stride in (2, 4, 8, 16, 32):
        h, w = -(-375 // stride), -(-1242 // stride)
        v, u = torch.meshgrid(torch.arange(h) * float(stride), torch.arange(w) * float(stride), indexing="ij")
        maps.append(torch.stack([u, v])[None])
    warped = FlatGroundIPM(grids, 1.65, 0.0)(maps, torch.from_numpy(KITTI_P).float()[None])
    for stride, grid, bev in zip((2, 4, 8, 16, 32), grids, warped, strict=True):
        x, z = grid.cell_centers()
        h = np.c_[x.ravel(), np.full(x.size, 1.65), z.ravel(), np.ones(x.size)] @ KITTI_P.T
        uv = (h[:, :2] / h[:, 2:]).reshape(*grid.shape, 2)
        inside = (h[:, 2].reshape(grid.shape) > 0) & (uv[..., 0] > stride) & (uv[..., 0] < 1242 - 2 * stride)
        inside &= (uv[..., 1] > stride) & (uv[..., 1] < 375 - 2 * stride)
        assert inside.any()
        np.testing.assert_allclose(bev[0, 0].numpy()[inside], uv[..., 0][inside], rtol=1e-4)
        np.testing.assert_allclose(bev[0, 1].numpy()[inside], uv[..., 1][inside], rtol=1e-4)


def test_lift_puts_a_pixel_at_a_depth_into_the_cell_under_that_point():
    grid = bev_grid_at_stride(BEVGrid(), 8)
    lift = LiftSplat([grid] * 5, (1,) * 5, 1.65, 0.0, bins=32)
    h, w = 47, 156  # 1242x375 at stride 8
    i, j, d = 40, 70, 5  # a pixel low in the image, 5th depth bin
    features = torch.zeros(1, 1, h, w)
    features[0, 0, i, j] = 1.0
    depth_probs = torch.zeros(1, 32, h, w)
    depth_probs[0, d, i, j] = 1.0
    bev = lift.splat(features, depth_probs, projection_at_stride(torch.from_numpy(KITTI_P).float()[None], 8), grid)
    # The same point by solving depth * (u, v, 1) = M X + p, at the input pixel (8 j, 8 i).
    depth = float(lift.depths[d])
    X = np.linalg.solve(KITTI_P[:, :3], depth * np.array([8.0 * j, 8.0 * i, 1.0]) - KITTI_P[:, 3])
    col, row = grid.to_pixel(X[0], X[2])
    assert bev.sum() == pytest.approx(1.0)
    assert bev[0, 0, int(row), int(col)] == pytest.approx(1.0)


def test_the_column_splat_equals_the_pixel_splat_where_rows_do_not_move_a_point():
    grid = bev_grid_at_stride(BEVGrid(), 8)
    lift = LiftSplat([grid] * 5, (1,) * 5, 1.65, 0.0, bins=24)
    h, w = 47, 156  # 1242x375 at stride 8
    torch.manual_seed(0)
    features = torch.rand(2, 3, h, w)
    depth_probs = torch.rand(2, 24, h, w).softmax(dim=1)
    P = projection_at_stride(torch.from_numpy(KITTI_P).float()[None].expand(2, 3, 4), 8)
    rays, origin = lift.rays_in_road_frame(P, h, w)
    by_columns = lift.splat_columns(features, depth_probs, rays.view(2, 3, h, w), origin, grid)
    by_pixels = lift.splat_pixels(features, depth_probs, rays, origin, grid)
    assert by_columns.shape == (2, 3, grid.rows, grid.cols) and by_pixels.sum() > 1
    torch.testing.assert_close(by_columns, by_pixels, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(lift.splat(features, depth_probs, P, grid), by_columns)


def test_mean_pooling_divides_a_cell_by_one_plus_its_depth_probability():
    grid = bev_grid_at_stride(BEVGrid(), 8)
    summing = LiftSplat([grid] * 5, (1,) * 5, 1.65, 0.0, bins=8, pooling="sum")
    averaging = LiftSplat([grid] * 5, (1,) * 5, 1.65, 0.0, bins=8, pooling="mean")
    h, w = 47, 156
    features = torch.zeros(1, 1, h, w)
    depth_probs = torch.zeros(1, 8, h, w)
    features[0, 0, 40, 70], features[0, 0, 41, 70] = 2.0, 4.0  # two pixels of one column, same depth bin: one cell
    depth_probs[0, 3, 40, 70], depth_probs[0, 3, 41, 70] = 1.0, 0.5
    P = projection_at_stride(torch.from_numpy(KITTI_P).float()[None], 8)
    summed, pooled = summing.pool(features, depth_probs, P, grid), averaging.pool(features, depth_probs, P, grid)
    (cell,) = torch.nonzero(summed[0, 0]).tolist()
    assert summed[0, 0, cell[0], cell[1]].item() == pytest.approx(2.0 * 1.0 + 4.0 * 0.5)
    assert pooled[0, 0, cell[0], cell[1]].item() == pytest.approx((2.0 + 2.0) / (1 + 1.5))
    assert torch.count_nonzero(pooled) == 1
