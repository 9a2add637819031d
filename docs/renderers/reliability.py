"""What verified reads cost (docs/results/reliability.json, written by benchmarks/bench_verified_reads.py)."""

from __future__ import annotations

from typing import Any

from common import stamp


def render(data: dict[str, Any]) -> str:
    wall, cpu = data["median_samples_per_second"], data.get("median_samples_per_cpu_second")
    busy = "; a long study ran beside it at nice 19" if data.get("another_study_running_at_nice_19") else ""
    header = "| training's sample preparation | samples/s | samples per CPU second |" if cpu else "| | samples/s |"
    lines = [header, "|---|---|---|" if cpu else "|---|---|"]
    for key, what in (("before", "the readers before the checks"), ("after", "every chunk, message and field checked")):
        lines.append(f"| {what} | {wall[key]:.1f} |" + (f" {cpu[key]:.1f} |" if cpu else ""))
    cost = f"**{data['cost_percent']:.1f} %** of the samples per second"
    if cpu:
        cost += f", **{data['cpu_cost_percent']:.1f} %** more CPU time per sample"
    lines += [
        "",
        f"Cost: {cost} (medians of {data['rounds']} turns of each, taken in turns, on {data['workload']}{busy}).",
        "",
        stamp(data["version"], data["date"], data["machine"], "python -m benchmarks.bench_verified_reads"),
    ]
    return "\n".join(lines)
