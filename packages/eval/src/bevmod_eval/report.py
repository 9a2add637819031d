"""report.json and report.md: one report dict, written as JSON and rendered as Markdown from the same numbers.

The dict (built by `bevmod_eval.evaluation.evaluate`) has ``meta`` (what was evaluated
and how), ``comparison`` (a row per checkpoint: the paper's Table 2),
``checkpoints`` (every figure of every checkpoint), ``figures`` (file names)
and ``paper`` (the paper's numbers, to set ours beside).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from bevmod_core.atomic import atomic_path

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


def json_safe(value: Any) -> Any:
    """NaN and infinities become null (JSON has neither); tuples become lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_report(out_dir: Path, report: dict[str, Any]) -> tuple[Path, Path]:
    """Write ``report.json`` and ``report.md`` into ``out_dir`` (each atomically); return their paths."""
    json_path, md_path = out_dir / "report.json", out_dir / "report.md"
    with atomic_path(json_path) as tmp:
        tmp.write_text(json.dumps(json_safe(report), indent=1, allow_nan=False) + "\n")
    with atomic_path(md_path) as tmp:
        tmp.write_text(render_markdown(report))
    return json_path, md_path


def pct(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}"


def fps(value: float | None) -> str:
    return "–" if value is None else f"{value:.1f}" if value < 100 else f"{value:.0f}"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def render_markdown(report: dict[str, Any]) -> str:
    meta, checkpoints, figures = report["meta"], report["checkpoints"], report["figures"]
    names = list(checkpoints)
    parts = [
        "# bevmod evaluation report",
        "",
        f"{meta['frames']['evaluated']} frames of {len(meta['frames']['drives'])} drive(s) "
        f"({', '.join(meta['frames']['drives'])}); {meta['frames']['selection']}.",
        f"Labels `{meta['labels']['path']}` (artifact `{meta['labels']['artifact_id']}`), flow "
        f"`{meta['flow']['path']}` (artifact `{meta['flow']['artifact_id']}`, {meta['flow']['backend']} at scale "
        f"{meta['flow']['scale']:g}). Grid {_grid_text(meta['grid'])}. Device: {meta['device']['name']}.",
        "",
        "## Comparison (the paper's Table 2)",
        "",
        "Percentages; fps on the device above. **mIoU** is the two-class mean (moving, static) of accumulated IoUs, "
        "the figure set beside the paper's 54.5 (why: below). The paper does not say what its fps covers (nor on "
        "which GPU); it is set beside the network alone at batch 1. The paper's rows are on KITTI, ours on the "
        "labels above: set side by side, not compared as equals.",
        "",
        _comparison_table(report),
        "",
        *[f"- `{name}`: {note}." for name, result in checkpoints.items() for note in result["notes"]],
        "",
        f"**Which number stands beside the paper's.** {meta['headline']['why']}",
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
                        f"{pct(checkpoints[n]['metrics']['per_range'][label][HEADLINE])} / "
                        f"{pct(checkpoints[n]['metrics']['per_range'][label]['moving_iou'])}"
                        for n in names
                    ],
                    str(report["paper"]["table3"].get(label, "–")),
                ]
                for label in checkpoints[names[0]]["metrics"]["per_range"]
            ],
        ),
        "",
        f"![per-range IoU]({figures['per_range']})",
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
                    pct(s["moving_iou"]),
                    pct(s["moving_recall"]),
                    pct(s["static_iou"]),
                    pct(s["static_recall"]),
                    str(s["moving_cells"]),
                    str(s["static_cells"]),
                ]
                for n in names
                for cls, s in checkpoints[n]["metrics"]["per_class"].items()
            ],
        ),
        "",
        "## Precision and recall",
        "",
        f"Over thresholds on the sigmoid; the dot is the decision threshold "
        f"{meta['conventions']['decision_threshold']:g}. AP in the legend.",
        "",
        f"![precision-recall curves]({figures['pr_curves']})",
        "",
        "## Qualitative results (the paper's Figure 5)",
        "",
        "Rows: camera frame, prediction, ground truth; red moving, blue static, the white triangle is the ego. "
        "Columns: the hardest frames (lowest moving IoU) and the best, at least "
        f"{meta['conventions']['shown_frames_min_gap']} frames apart within a drive.",
        "",
    ]
    for name in names:
        shown = checkpoints[name]["shown_frames"]
        listed = "; ".join(
            f"{s['kind']}: {s['drive']} #{s['frame']} (moving IoU {pct(s['moving_iou'])} %)" for s in shown
        )
        parts += [f"### `{name}`", "", listed or "no frame with a moving object to show", ""]
        if name in figures["qualitative"]:
            parts += [f"![qualitative results of {name}]({figures['qualitative'][name]})", ""]
    parts += ["## Speed", "", _speed_text(report), "", "## Files", "", _files_text(report), ""]
    return "\n".join(parts)


def _comparison_table(report: dict[str, Any]) -> str:
    batches = report["meta"]["speed"]["batch_sizes"]
    header = [
        "checkpoint",
        "variant",
        "**mIoU**",
        "moving IoU",
        "per-frame moving IoU",
        "static IoU",
        "moving P",
        "moving R",
        "moving AP",
        *[f"fps model b{b}" for b in batches],
        "fps pipeline",
    ]
    rows = [
        [
            f"`{row['name']}`",
            row["variant"],
            f"**{pct(row[HEADLINE])}**",
            pct(row["moving_iou"]),
            pct(row["frame_mean_moving_iou"]),
            pct(row["static_iou"]),
            pct(row["moving_precision"]),
            pct(row["moving_recall"]),
            pct(row["moving_ap"]),
            *[fps(row["fps_model"][b]) for b in batches],
            fps(row["fps_pipeline"]),
        ]
        for row in report["comparison"]
    ]
    rows += [
        [
            f"paper: {p['experiment']}",
            f"{p['motion']}, {p['head']}",
            str(p["miou"]),
            *[""] * 6,
            *[str(p["fps"]) if b == "1" else "" for b in batches],
            "",
        ]
        for p in report["paper"]["table2"]
    ]
    return table(header, rows)


def _grid_text(grid: dict[str, float]) -> str:
    return (
        f"x {grid['x_min']:g}..{grid['x_max']:g} m, z {grid['z_min']:g}..{grid['z_max']:g} m, {grid['cell']:g} m cells"
    )


def _speed_text(report: dict[str, Any]) -> str:
    speed = report["meta"]["speed"]
    batches = speed["batch_sizes"]
    rows = []
    for name, result in report["checkpoints"].items():
        model, pipeline = result["speed"]["model"], result["speed"]["pipeline"]
        stages = pipeline["ms_per_frame"]
        rows.append(
            [
                f"`{name}`",
                *[f"{model[b]['ms_per_batch']:.1f} ms ({fps(model[b]['fps'])} fps)" for b in batches],
                fps(pipeline["fps"]),
                f"{pipeline['frames']} of {pipeline['drive']}",
                "–" if result["speed"]["load_average_1min"] is None else f"{result['speed']['load_average_1min']:.1f}",
                *[f"{stages[k]:.1f}" if k in stages else "–" for k in speed["stages"]],
            ]
        )
    return "\n".join(
        [
            f"On {report['meta']['device']['name']}. Model alone: random inputs of the input size, warm (after "
            f"{speed['warmup']} untimed runs), `torch.inference_mode`, {speed['iterations']} timed runs. Pipeline: one "
            f"frame at a time over up to {speed['pipeline_frames']} consecutive frames (after as many as "
            f"{speed['warmup']} untimed ones), flow computed from the previous frame with the flow cache's backend and "
            f"parameters; {speed['pipeline_definition']}",
            "",
            table(
                [
                    "checkpoint",
                    *[f"model, batch {b}" for b in batches],
                    "pipeline fps",
                    "frames timed",
                    "load average",
                    *[f"{k} (ms/frame)" for k in speed["stages"]],
                ],
                rows,
            ),
        ]
    )


def _files_text(report: dict[str, Any]) -> str:
    files = report["files"]
    return "\n".join(
        [
            f"- `{files['report_json']}`: every number above and more (PR curves point by point, cell counts), with "
            "a `meta` block: checkpoints, labels and flow identities, grid, metric conventions, device, versions.",
            f"- `{files['predictions']}`: each checkpoint's predictions on the labels' timestamps (Foxglove protobuf "
            "schemas). Open it together with the labels MCAP in Foxglove (open both files at once) and add a 3D panel "
            "with `/bev/labels` and `/bev/predictions/<checkpoint>` (Grid, colour by `moving`), or Image panels with "
            "`/camera/image_02`, `/bev/labels/image` and `/bev/predictions/<checkpoint>/image`.",
            f"- `{report['figures']['per_range']}`, `{report['figures']['pr_curves']}` and the qualitative grids under "
            "`figures/`: PNG.",
        ]
    )
