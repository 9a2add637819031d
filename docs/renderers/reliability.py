"""What verified reads cost (docs/results/reliability.json, written by benchmarks/bench_verified_reads.py)."""

from __future__ import annotations

from typing import Any

from common import stamp


def render(data: dict[str, Any]) -> str:
    medians = data["median_samples_per_second"]
    busy = "; a long study ran beside it at nice 19" if data.get("another_study_running_at_nice_19") else ""
    lines = [
        "| training's sample preparation | samples/s (median of turns) |",
        "|---|---|",
        f"| the readers before the checks | {medians['before']:.1f} |",
        f"| every chunk, message and field checked | {medians['after']:.1f} |",
        "",
        f"Cost: **{data['cost_percent']:.1f} %** of the samples per second, on {data['workload']}, "
        f"{data['rounds']} turns of each, taken in turns{busy}.",
        "",
        stamp(data["version"], data["date"], data["machine"], "python benchmarks/bench_verified_reads.py"),
    ]
    return "\n".join(lines)
