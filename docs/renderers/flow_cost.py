"""What each flow backend costs on a CPU for a whole dataset (docs/flow.md), from docs/results/flow.json."""

from __future__ import annotations

from typing import Any

from common import stamp

KITTI_RAW_PAIRS = 44_850  # KITTI raw's frames with a predecessor in their drive (about 45,000 in 150 drives)


def render(data: dict[str, Any]) -> str:
    rows = [r for r in data["rows"] if r["batch"] == 1]
    shown = [r for r in rows if r["backend"] == "raft" or r["default"]]
    sizes = list(rows[0]["pairs_per_second"])
    lines = [
        "| backend | preset | "
        + " | ".join(f"CPU s per pair at {s.replace('x', '×')}" for s in sizes)
        + " | "
        + " | ".join(f"core-hours for KITTI raw at {s.replace('x', '×')}" for s in sizes)
        + " |",
        "|---|---|" + "---|" * (2 * len(sizes)),
    ]
    for row in shown:
        rates = [row["pairs_per_second"][s] for s in sizes]
        cells = [row["backend"], row["preset"], *(f"{1 / r:.3f}" for r in rates)]
        cells += [f"{KITTI_RAW_PAIRS / r / 3600:.1f}" for r in rates]
        lines.append("| " + " | ".join(cells) + " |")
    raft = next((r for r in shown if r["backend"] == "raft"), None)
    dis = next((r for r in shown if r["default"]), None)
    if raft and dis:
        full = sizes[-1]
        ratio = dis["pairs_per_second"][full] / raft["pairs_per_second"][full]
        lines += [
            "",
            f"At {full.replace('x', '×')} RAFT {raft['preset']} costs {ratio:.0f} times DIS {dis['preset']}'s CPU "
            f"time per pair. KITTI raw: {KITTI_RAW_PAIRS:,} pairs; divide the core-hours by the cores that run "
            "workers (`--workers`, one process per core), or by the machines of `--shard K/N`.",
        ]
    lines += ["", stamp(data["bevmod_version"], data["date"], data.get("cpu") or data["machine"], data["command"])]
    return "\n".join(lines) + "\n"
