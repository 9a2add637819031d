"""report.json and report.md: one typed `Report` (`bevmod_eval.schema`), written as JSON and rendered as Markdown.

The Markdown is rendered from the same object as the JSON, so the two never
disagree; the paper's numbers (`PAPER`) are set beside ours.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import InputError
from bevmod_eval.schema import Report

HEADLINE = "mean_iou_moving_static"
HEADLINE_WHY = (
    'The paper reports one "mIoU" without saying over what. Beside its 54.5 we set the two-class mean '
    "(moving, static) of IoUs accumulated over all cells of all frames: the standard semantic-segmentation mIoU "
    "(per-class IoU over the whole set, averaged over classes) over the two classes the paper's network outputs "
    '("Moving and Static"). The other readings are in the table as well: the moving IoU alone; the per-frame '
    'mean moving IoU (Table 3\'s "mIoU over all the images" may mean that); and the moving/background mean, '
    "which on near-empty BEV maps stays near 50 % plus half the moving IoU, so it cannot tell models apart well."
)
PAPER: dict[str, Any] = {
    "source": "Rashed et al., BEV-MODNet, ITSC 2021: Table 2 (mIoU, fps) and Table 3 (mIoU per range), on KITTI",
    "table2": [
        {
            "experiment": "{RGB + Optical Flow} + IPM re-projection",
            "motion": "flow",
            "head": "front",
            "miou": 47.9,
            "fps": 73,
        },
        {
            "experiment": "{RGB + RGB (prev)} end-to-end BEV output",
            "motion": "rgb_prev",
            "head": "bev",
            "miou": 53.3,
            "fps": 85,
        },
        {
            "experiment": "{RGB + Optical Flow} end-to-end BEV output",
            "motion": "flow",
            "head": "bev",
            "miou": 54.5,
            "fps": 85,
        },
    ],
    "table3": {"0-10 m": 51.8, "10-20 m": 53.5, "20-30 m": 55.2, "30-40 m": 55.8, "40-50 m": 53.8},
}


def write_report(out_dir: Path, report: Report) -> tuple[Path, Path]:
    """Write ``report.json`` and ``report.md`` into ``out_dir`` (each atomically); return their paths."""
    json_path, md_path = out_dir / "report.json", out_dir / "report.md"
    with atomic_path(json_path) as tmp:
        tmp.write_text(json.dumps(report.to_json(), indent=1, allow_nan=False) + "\n")
    with atomic_path(md_path) as tmp:
        tmp.write_text(render_markdown(report))
    return json_path, md_path


def read_report(path: Path) -> Report:
    """A report.json read back into its types."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError("report does not exist", path) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"report is not JSON ({exc})", path) from None
    return Report.from_json(data, str(path))


def pct(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}"


def fps(value: float | None) -> str:
    return "–" if value is None else f"{value:.1f}" if value < 100 else f"{value:.0f}"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def render_markdown(report: Report) -> str:
    meta, checkpoints, figures = report.meta, report.checkpoints, report.figures
    names = list(checkpoints)
    first = checkpoints[names[0]].metrics
    parts = [
        "# bevmod evaluation report",
        "",
        f"{meta.frames.evaluated} frames of {len(meta.frames.drives)} drive(s) "
        f"({', '.join(meta.frames.drives)}); {meta.frames.selection}.",
        f"Labels `{meta.labels['path']}` (artifact `{meta.labels['artifact_id']}`), flow "
        f"`{meta.flow['path']}` (artifact `{meta.flow['artifact_id']}`, {meta.flow['backend']} at scale "
        f"{meta.flow['scale']:g}). Grid {_grid_text(meta.grid)}. Device: {meta.device['name']}. "
        f"bevmod {meta.code.get('version')}"
        + (f" at commit `{meta.code['commit'][:10]}`" if meta.code.get("commit") else "")
        + (" (uncommitted changes)" if meta.code.get("dirty") else "")
        + ".",
        "",
        "## Comparison (the paper's Table 2)",
        "",
        "Percentages; fps on the device above. **mIoU** is the two-class mean (moving, static) of accumulated IoUs, "
        "the figure set beside the paper's 54.5 (why: below). Each checkpoint is decided at its threshold (chosen on "
        'its validation drives when it records one); the same network decided at 0.5 is in the columns "at 0.5". '
        "The paper does not say what its fps covers (nor on which GPU); it is set beside the network alone at batch "
        "1. The paper's rows are on KITTI, ours on the labels above: set side by side, not compared as equals.",
        "",
        _comparison_table(report),
        "",
        *[
            f"- `{name}`: threshold {result.threshold:g}, {result.threshold_source}."
            for name, result in checkpoints.items()
        ],
        *[f"- `{name}`: {note}." for name, result in checkpoints.items() for note in result.notes],
        "",
        f"**Which number stands beside the paper's.** {meta.headline['why']}",
        "",
        "## Per range (the paper's Table 3)",
        "",
        "Rows of the grid whose cell centres lie in each 10 m forward bin; mIoU (two-class) / moving IoU, in %.",
        "",
        table(
            ["range", *[f"`{n}`" for n in names], "paper (mIoU)"],
            [
                [
                    label,
                    *[
                        f"{pct(checkpoints[n].metrics.per_range[label].mean_iou_moving_static)} / "
                        f"{pct(checkpoints[n].metrics.per_range[label].moving_iou)}"
                        for n in names
                    ],
                    str(report.paper["table3"].get(label, "–")),
                ]
                for label in first.per_range
            ],
        ),
        "",
        f"![per-range IoU]({figures.per_range})",
        "",
        "## Per class",
        "",
        "The prediction has no class: a class's IoU is scored on its cells and the cells of no object (other "
        "objects' cells ignored); recall is over the class's own cells. In %.",
        "",
        table(
            [
                "checkpoint",
                "class",
                "moving IoU",
                "moving recall",
                "static IoU",
                "static recall",
                "moving cells",
                "static cells",
            ],
            [
                [
                    f"`{n}`",
                    cls,
                    pct(s.moving_iou),
                    pct(s.moving_recall),
                    pct(s.static_iou),
                    pct(s.static_recall),
                    str(s.moving_cells),
                    str(s.static_cells),
                ]
                for n in names
                for cls, s in checkpoints[n].metrics.per_class.items()
            ],
        ),
        "",
        "## Precision and recall",
        "",
        "Over thresholds on the sigmoid; the dot is each checkpoint's decision threshold. AP in the legend.",
        "",
        f"![precision-recall curves]({figures.pr_curves})",
        "",
        "## Numeric precision and flip averaging",
        "",
        "The same checkpoint on the same frames at each precision (bf16: autocast to bfloat16 with channels-last "
        "memory; int8: quantized by NNCF in OpenVINO, calibrated on frames of its training drives), and in torch "
        "where another runtime scored, decided at the same threshold, and where it is flip-averaged also without "
        "that, at the threshold chosen for it; IoUs in %, and the largest difference of any probability from the "
        "first row's (the scored network).",
        "",
        _precision_table(report),
        "",
        "## Qualitative results (the paper's Figure 5)",
        "",
        "Rows: camera frame, prediction, ground truth; red moving, blue static, the white triangle is the ego. "
        "Columns: the hardest frames (lowest moving IoU) and the best, at least "
        f"{meta.conventions['shown_frames_min_gap']} frames apart within a drive.",
        "",
    ]
    for name in names:
        shown = checkpoints[name].shown_frames
        listed = "; ".join(f"{s.kind}: {s.drive} #{s.frame} (moving IoU {pct(s.moving_iou)} %)" for s in shown)
        parts += [f"### `{name}`", "", listed or "no frame with a moving object to show", ""]
        if name in figures.qualitative:
            parts += [f"![qualitative results of {name}]({figures.qualitative[name]})", ""]
    parts += ["## Speed", "", _speed_text(report), "", "## Files", "", _files_text(report), ""]
    return "\n".join(parts)


def _comparison_table(report: Report) -> str:
    batches = report.meta.speed["batch_sizes"]
    header = ["checkpoint", "variant", "**mIoU**", "moving IoU", "per-frame moving IoU", "static IoU", "moving P",
              "moving R", "moving AP", "threshold", "mIoU at 0.5", "moving IoU at 0.5",
              *[f"fps model b{b}" for b in batches], "fps pipeline"]  # fmt: skip
    rows = [
        [
            f"`{row.name}`",
            row.variant,
            f"**{pct(row.mean_iou_moving_static)}**",
            pct(row.moving_iou),
            pct(row.frame_mean_moving_iou),
            pct(row.static_iou),
            pct(row.moving_precision),
            pct(row.moving_recall),
            pct(row.moving_ap),
            f"{row.threshold:g}",
            pct(row.mean_iou_at_half),
            pct(row.moving_iou_at_half),
            *[fps(row.fps_model.get(b)) for b in batches],
            fps(row.fps_pipeline),
        ]
        for row in report.comparison
    ]
    rows += [
        [f"paper: {p['experiment']}", f"{p['motion']}, {p['head']}", str(p["miou"]), *[""] * 9,
         *[str(p["fps"]) if b == "1" else "" for b in batches], ""]
        for p in report.paper["table2"]
    ]  # fmt: skip
    return table(header, rows)


def _precision_table(report: Report) -> str:
    rows = [
        [f"`{name}`", score.precision, score.runtime, "yes" if score.flip_average else "no",
         "" if score.threshold is None else f"{score.threshold:g}", pct(score.mean_iou_moving_static),
         pct(score.moving_iou), pct(score.static_iou), f"{score.max_probability_difference:.4f}",
         *[fps(result.speed.model[b].fps) if i == 0 else "" for b in report.meta.speed["batch_sizes"][:1]]]
        for name, result in report.checkpoints.items()
        for i, score in enumerate(result.precisions)
    ]  # fmt: skip
    return table(
        ["checkpoint", "precision", "runtime", "flip averaged", "threshold", "mIoU", "moving IoU", "static IoU",
         "max |Δp|", "fps model b1"],
        rows,
    )  # fmt: skip


def _grid_text(grid: dict[str, float]) -> str:
    return (
        f"x {grid['x_min']:g}..{grid['x_max']:g} m, z {grid['z_min']:g}..{grid['z_max']:g} m, {grid['cell']:g} m cells"
    )


def _speed_text(report: Report) -> str:
    speed = report.meta.speed
    batches = speed["batch_sizes"]
    rows = []
    for name, result in report.checkpoints.items():
        model, pipeline = result.speed.model, result.speed.pipeline
        stages = pipeline.ms_per_frame
        load = result.speed.load_average_1min
        rows.append(
            [
                f"`{name}`",
                f"{result.speed.precision}, {result.speed.runtime}",
                *[f"{model[b].ms_per_batch:.1f} ms ({fps(model[b].fps)} fps)" for b in batches],
                fps(pipeline.fps),
                f"{pipeline.frames} of {pipeline.drive}",
                "–" if load is None else f"{load:.1f}",
                *[f"{stages[k]:.1f}" if k in stages else "–" for k in speed["stages"]],
            ]
        )
    return "\n".join(
        [
            f"On {report.meta.device['name']}. Model alone: random inputs of the input size, warm (after "
            f"{speed['warmup']} untimed runs), `torch.inference_mode`, {speed['iterations']} timed runs. Pipeline: one "
            f"frame at a time over up to {speed['pipeline_frames']} consecutive frames (after as many as "
            f"{speed['warmup']} untimed ones), through the steps of `bevmod_model.Predictor` that `bevmod predict` "
            f"runs, flow computed from the previous frame with the flow cache's backend and parameters; "
            f"{speed['pipeline_definition']}",
            "",
            table(
                [
                    "checkpoint",
                    "precision, runtime",
                    *[f"model, batch {b}" for b in batches],
                    "pipeline fps",
                    "frames timed",
                    "load average",
                    *[f"{k} (ms/frame)" for k in speed["stages"]],
                ],
                rows,
            ),
            "",
            *[
                f"- `{name}` ran in {result.speed.runtime} {result.speed.precision}: {result.speed.runtime_why}."
                for name, result in report.checkpoints.items()
                if result.speed.runtime_why
            ],
        ]
    )


def _files_text(report: Report) -> str:
    files = report.files
    return "\n".join(
        [
            f"- `{files.report_json}`: every number above and more (PR curves point by point, cell counts), with "
            "a `meta` block: checkpoints, labels and flow identities, grid, metric conventions, device, versions.",
            f"- `{files.predictions}`: each checkpoint's predictions on the labels' timestamps (Foxglove protobuf "
            "schemas). Open it together with the labels MCAP in Foxglove (open both files at once) and add a 3D panel "
            "with `/bev/labels` and `/bev/predictions/<checkpoint>` (Grid, colour by `moving`), or Image panels with "
            "`/camera/image_02`, `/bev/labels/image` and `/bev/predictions/<checkpoint>/image`.",
            f"- `{report.figures.per_range}`, `{report.figures.pr_curves}` and the qualitative grids under "
            "`figures/`: PNG.",
        ]
    )
