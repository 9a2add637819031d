"""The demo's runs judged on three unseen seeds (docs/results/unseen-seeds.json, `benchmarks.studies.unseen_seeds`).

One row per run (its variant, the flow backend it trained on, with or without ego-motion inputs): its validation
figure (where it chose its epoch and threshold), its moving IoU on each unseen seed's drives, their minimum and mean,
and the mean moving IoU at 30-40 m; then, per configuration, the mean over its training seeds and each seed's.
"""

from __future__ import annotations

import statistics
from collections import defaultdict
from typing import Any

from common import stamp


def _pct(x: float | None) -> str:
    return "" if x is None else f"{100 * x:.1f}"


def render(data: dict[str, Any]) -> str:
    seeds = [str(s) for s in data["seeds"]]
    lines = [
        "| run | variant | flow | ego-motion | seed | validation | "
        + " | ".join(f"seed {s}" for s in seeds)
        + " | min | mean | 30-40 m |",
        "|---|---|---|---|---:|---:|" + "---:|" * (len(seeds) + 3),
    ]
    by_config: dict[tuple[str, str, bool], list[float]] = defaultdict(list)
    for row in data["rows"]:
        figures = [row["seeds"][s]["moving_iou"] for s in seeds]
        far = statistics.fmean(row["seeds"][s]["moving_iou_per_range"][3] or 0.0 for s in seeds)
        lines.append(
            f"| {row['name']} | `{row['variant']}` | {row['flow_backend']} | {'yes' if row['ego_motion'] else 'no'} | "
            f"{row['seed']} | "
            f"{_pct(row['validation_moving_iou'])} | {' | '.join(_pct(f) for f in figures)} | "
            f"{_pct(row['min_moving_iou'])} | {_pct(row['mean_moving_iou'])} | {_pct(far)} |"
        )
        by_config[(row["variant"], row["flow_backend"], row["ego_motion"])].append(row["mean_moving_iou"])
    lines += [
        "",
        "| variant | flow | ego-motion | runs | mean over seeds | the runs' means |",
        "|---|---|---|---:|---:|---|",
    ]
    for (variant, backend, ego), means in by_config.items():
        lines.append(
            f"| `{variant}` | {backend} | {'yes' if ego else 'no'} | {len(means)} | {_pct(statistics.fmean(means))} | "
            f"{', '.join(_pct(m) for m in means)} |"
        )
    machine = "; ".join(data["machines"])
    lines += ["", stamp(data["version"], data["date"], machine, data["command"])]
    lines.append(
        f"Moving IoU in %, on {data['drives_per_seed']} drives x {data['frames']} frames of each unseen seed, at the "
        "threshold and flip averaging each run's validation drives chose, in fp32; trained in "
        + " and ".join(sorted({row["precision"] for row in data["rows"]}))
        + " (`--precision auto` on this CPU)."
    )
    return "\n".join(lines)
