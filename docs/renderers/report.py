"""Tables from a `bevmod eval` report.json (`bevmod_eval.schema.Report`): the study's Table 2 and Table 3, and the
README's short table. Figures in %, the best of each column in bold where more than one model is compared."""

from __future__ import annotations

import re
from typing import Any

from common import stamp

SHORT = {  # bevmod_train variant -> what the tables call it
    "depth": "RGB + flow, lift-splat, LiDAR-supervised depth (`depth`)",
    "lift": "RGB + flow, lift-splat (`lift`)",
    "flow": "paper: RGB + flow, end-to-end BEV (`flow`)",
    "rgb_prev": "paper: RGB + RGB(prev), end-to-end BEV (`rgb_prev`)",
    "front": "paper: RGB + flow, front view + IPM (`front`)",
}
PAPER_ROW = {("flow", "bev"): 2, ("rgb_prev", "bev"): 1, ("flow", "front"): 0}  # index in the paper's Table 2


def _pct(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}"


def _bold_best(rows: list[list[str]], columns: range) -> None:
    """Bold each column's largest figure (ties all bold), where more than one row competes."""
    if len(rows) < 2:
        return
    for c in columns:
        values = [float(r[c]) for r in rows if r[c] not in ("–", "")]
        if values:
            best = max(values)
            for r in rows:
                if r[c] not in ("–", "") and float(r[c]) == best:
                    r[c] = f"**{r[c]}**"


def _checkpoints(data: dict[str, Any]) -> list[tuple[dict[str, Any], dict[str, Any], dict[str, Any]]]:
    """(comparison row, checkpoint result, checkpoint meta) of every model, in the report's order."""
    meta = {m["name"]: m for m in data["meta"]["checkpoints"]}
    return [(row, data["checkpoints"][row["name"]], meta[row["name"]]) for row in data["comparison"]]


def _variant(meta: dict[str, Any]) -> str:
    return meta["record"]["variant"]


def _made_by(data: dict[str, Any]) -> str:
    meta = data["meta"]
    frames = meta["frames"]
    numbers = [re.sub(r".*_drive_(\d+)_sync$", r"\1", name) for name in frames["drives"]]
    drives = f"drive {numbers[0]}" if len(numbers) == 1 else f"{len(numbers)} drives, {numbers[0]}–{numbers[-1]}"
    made = stamp(meta["code"]["version"], meta["created_utc"], meta["device"]["name"], meta["command"])
    scored = f"Scored on {frames['evaluated']} frames of {drives}, which no training and no choice saw."
    return f"{made} {scored}" + (" Transcribed from the figures that run printed." if "transcribed" in data else "")


def table2(data: dict[str, Any]) -> str:
    """Table 2: every model's mIoU and its readings, AP, threshold, flip averaging and fps, beside the paper's."""
    paper = data["paper"]["table2"]
    header = (
        "| configuration | mIoU | moving IoU | moving AP | moving P | moving R | static IoU | threshold | flip-averaged "
        "| fps (network, b=1) | fps (pipeline) | paper: mIoU, fps |"
    )
    rows = []
    for row, result, meta in _checkpoints(data):
        config = meta["model_config"]
        index = PAPER_ROW.get((config["motion"], config["head"]))
        ours = _variant(meta) in ("flow", "rgb_prev", "front")
        reference = f"{paper[index]['miou']}, {paper[index]['fps']}" if ours and index is not None else "–"
        fps = row["fps_model"].get("1")
        rows.append(
            [
                SHORT.get(_variant(meta), row["variant"]),
                _pct(row["mean_iou_moving_static"]),
                _pct(row["moving_iou"]),
                _pct(row["moving_ap"]),
                _pct(row["moving_precision"]),
                _pct(row["moving_recall"]),
                _pct(row["static_iou"]),
                f"{row['threshold']:.2f}",
                "yes" if result["precisions"][0].get("flip_average") else "no",
                "–" if fps is None else f"{fps:.0f}",
                "–" if row["fps_pipeline"] is None else f"{row['fps_pipeline']:.0f}",
                reference,
            ]
        )
    _bold_best(rows, range(1, 7))
    lines = [header, "|" + "---|" * 12, *("| " + " | ".join(r) + " |" for r in rows)]
    return "\n".join(lines) + "\n\n" + _made_by(data) + _load(data)


def table3(data: dict[str, Any]) -> str:
    """Table 3: mIoU / moving IoU per 10 m of forward distance, beside the paper's mIoU of its `flow` model."""
    models = _checkpoints(data)
    ranges = list(models[0][1]["metrics"]["per_range"])
    paper = data["paper"]["table3"]
    header = "| range | " + " | ".join(f"`{_variant(m)}`" for _, _, m in models) + " | paper (mIoU, `flow`) |"
    lines = [header, "|" + "---|" * (len(models) + 2)]
    for name in ranges:
        cells = []
        for _, result, _ in models:
            region = result["metrics"]["per_range"][name]
            cells.append(f"{_pct(region['mean_iou_moving_static'])} / {_pct(region['moving_iou'])}")
        lines.append(f"| {name.replace('-', '–')} | " + " | ".join(cells) + f" | {paper.get(name, '–')} |")
    return "\n".join(lines) + "\n\n" + _made_by(data)


def summary(data: dict[str, Any]) -> str:
    """The README's table: each model's mIoU, moving IoU and AP, and the network's fps."""
    lines = ["| model | mIoU | moving IoU | moving AP | fps (network, b=1) |", "|---|---|---|---|---|"]
    for row, _, meta in _checkpoints(data):
        fps = row["fps_model"].get("1")
        lines.append(
            f"| {SHORT.get(_variant(meta), row['variant'])} | {_pct(row['mean_iou_moving_static'])} | "
            f"{_pct(row['moving_iou'])} | {_pct(row['moving_ap'])} | {'–' if fps is None else f'{fps:.0f}'} |"
        )
    return "\n".join(lines) + "\n\n" + _made_by(data) + _load(data)


def demo(data: dict[str, Any]) -> str:
    """The comparison `bevmod demo` prints at its end, from its report."""
    lines = [
        "| run | variant | mIoU (moving, static) | moving IoU | moving AP | static IoU | fps (model, b=1) | fps (pipeline) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in data["comparison"]:
        fps = row["fps_model"].get("1")
        pipeline = row["fps_pipeline"]
        lines.append(
            f"| {row['name']} | {row['variant']} | {_pct(row['mean_iou_moving_static'])} | {_pct(row['moving_iou'])} | "
            f"{_pct(row['moving_ap'])} | {_pct(row['static_iou'])} | {'n/a' if fps is None else f'{fps:.1f}'} | "
            f"{'n/a' if pipeline is None else f'{pipeline:.1f}'} |"
        )
    return "\n".join(lines) + "\n\n" + _made_by(data) + _load(data)


def _load(data: dict[str, Any]) -> str:
    """Where the fps were timed on a busy machine, say so: other work slows them, not the accuracy."""
    loads = [r["speed"].get("load_average_1min") for r in data["checkpoints"].values() if r.get("speed")]
    cores = data["meta"]["device"].get("cpu_count") or 1
    worst = max((x for x in loads if x is not None), default=0.0)
    if worst <= cores:
        return ""
    return f" The fps were timed at a load average of {worst:.1f} on {cores} cores (other work running): they are low."
