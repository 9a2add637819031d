"""The report's pieces read back by readers that did not write them: MCAP with protobuf decoding, PNG with OpenCV."""

from __future__ import annotations

import json

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bevmod_core.foxglove import T_camera_grid, grid_layers
from bevmod_core.grid import BEVGrid
from bevmod_core.predictions import (
    METADATA_NAME,
    TOPIC_LABELS_IMAGE,
    PredictionsWriter,
    bev_image_topic,
    bev_topic,
    camera_topic,
)
from bevmod_core.render import EGO, MOVING, STATIC, bev_image
from bevmod_eval.figures import ShownFrame, choose_frames, pr_curves, qualitative_grid, range_bars, save_png
from bevmod_eval.metrics import BevMetrics, FrameResult

GRID = BEVGrid(x_min=-5, x_max=5, z_min=0, z_max=10, cell=0.5)


def test_bev_image_colours_and_ego():
    moving = np.zeros(GRID.shape, bool)
    static = np.zeros(GRID.shape, bool)
    moving[0, 0] = static[0, 0] = True  # both: moving drawn over static
    static[0, 5] = True
    image = bev_image(moving, static, GRID, scale=2)
    assert image.shape == (40, 40, 3)
    assert tuple(image[0, 0]) == MOVING and tuple(image[1, 11]) == STATIC
    assert tuple(image[-2, 20]) == EGO  # bottom centre: the ego


def test_grid_pose_maps_cells_to_camera_points():
    T = T_camera_grid(GRID)
    # the centre of cell (row 0, col 0) in the grid's own frame is (0.25, 0.25, 0)
    point = T @ np.array([0.25, 0.25, 0.0, 1.0])
    x, z = GRID.to_metric(np.array([0.5]), np.array([0.5]))
    np.testing.assert_allclose(point[:3], [x[0], 1.65, z[0]])  # on the road, where the labels' grid lies
    assert np.isclose(np.linalg.det(T[:3, :3]), 1.0)


def test_choose_frames_hard_then_good_apart_in_time():
    results = [
        FrameResult(("a", 0), 0.9, 10, 10),
        FrameResult(("a", 1), 0.95, 10, 10),  # best, but beside frame 0 would do too; frame 0 is then too close
        FrameResult(("a", 30), 0.1, 10, 2),
        FrameResult(("b", 0), 0.0, 0, 5),  # a false alarm is a hard case
        FrameResult(("b", 5), None, 0, 0),  # empty in both: never shown
        FrameResult(("b", 50), 0.5, 10, 10),
    ]
    chosen = choose_frames(results, good=2, hard=2, min_gap=10)
    assert [(kind, r.key) for kind, r in chosen] == [
        ("hard", ("b", 0)),
        ("hard", ("a", 30)),
        ("good", ("a", 1)),
        ("good", ("b", 50)),
    ]


def _shown(kind: str, iou: float) -> ShownFrame:
    gt = np.zeros(GRID.shape, bool)
    gt[5:8, 8:11] = True
    return ShownFrame(
        kind, "drive", 3, iou, np.full((30, 100, 3), 128, np.uint8), gt, np.zeros_like(gt), gt, np.zeros_like(gt)
    )


def test_figures_are_pngs_an_image_reader_opens(tmp_path):
    metrics = {"ckpt": BevMetrics(GRID, {"Car": 1}), "other": BevMetrics(GRID, {"Car": 1})}
    rng = np.random.default_rng(0)
    for m in metrics.values():
        gt = np.zeros(GRID.shape, bool)
        gt[4:8, 8:12] = True
        m.add(("d", 0), rng.random(GRID.shape), rng.random(GRID.shape), gt, ~gt, gt.astype(np.uint8))
    summaries = {name: m.summary() for name, m in metrics.items()}
    paths = [
        save_png(qualitative_grid([_shown("hard", 0.1), _shown("good", 0.9)], GRID, "ckpt"), tmp_path / "q.png"),
        save_png(
            range_bars({n: s.per_range for n, s in summaries.items()}, [("moving_iou", "moving IoU")]),
            tmp_path / "r.png",
        ),
        save_png(
            pr_curves({n: s.pr_curves for n, s in summaries.items()}, dict.fromkeys(summaries, 0.5)),
            tmp_path / "pr.png",
        ),
    ]
    for path in paths:
        image = cv2.imread(str(path))
        assert image is not None and image.shape[0] > 100 and image.shape[1] > 100
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pr.png", "q.png", "r.png"]  # no partial files left


def test_predictions_mcap_decodes_message_by_message(tmp_path):
    path = tmp_path / "predictions.mcap"
    prob = np.zeros(GRID.shape, np.float32)
    prob[2, 3] = 0.75
    with PredictionsWriter(path, GRID, {"artifact_id": "abc"}) as writer:
        for frame, stamp in ((1, 1_000), (2, 2_000)):
            writer.add_labels("drive_a", frame, stamp, prob > 0.5, np.zeros(GRID.shape, bool))
            writer.add_frame("bev", "drive_a", frame, stamp, prob, 1 - prob, 0.5)
            front = (np.zeros((8, 16)), np.ones((8, 16)))
            writer.add_frame("front", "drive_a", frame, stamp, prob, prob, 0.5, front_prob=front)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        messages = list(reader.iter_decoded_messages())
        metadata = {m.name: json.loads(m.metadata["json"]) for m in reader.iter_metadata()}
    topics = sorted({channel.topic for _, channel, _, _ in messages})
    assert topics == sorted(
        [
            TOPIC_LABELS_IMAGE,
            bev_topic("bev"),
            bev_image_topic("bev"),
            bev_topic("front"),
            bev_image_topic("front"),
            camera_topic("front"),
        ]
    )
    assert len(messages) == 2 * 6
    assert {message.log_time for _, _, message, _ in messages} == {1_000, 2_000}
    assert metadata[METADATA_NAME] == {"artifact_id": "abc"}
    for _, channel, _, decoded in messages:
        assert channel.metadata["drive"] == "drive_a"
        if channel.topic == bev_topic("bev"):
            layers = grid_layers(decoded)
            assert layers["moving"][2, 3] == 1 and layers["moving"].sum() == 1
            assert layers["moving_prob"][2, 3] == round(0.75 * 255)
            assert layers["static"].sum() == GRID.rows * GRID.cols - 1
        elif channel.topic.endswith("image") or channel.topic.startswith("/camera"):
            image = cv2.imdecode(np.frombuffer(decoded.data, np.uint8), cv2.IMREAD_COLOR)
            assert image is not None and decoded.format == "png"
