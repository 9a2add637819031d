"""The flow backends' table (docs/flow.md) from docs/results/flow.json, written by benchmarks/bench_flow_quality.py."""

from __future__ import annotations

from typing import Any

from common import stamp


def _quality(row: dict[str, Any], where: str) -> list[str]:
    figures = row.get(where)
    if not figures:
        return ["", ""]
    return [f"{figures['epe']:.3f}", f"{figures['fl_all']:.2f} %"]


def render(data: dict[str, Any]) -> str:
    rows = data["rows"]
    sizes = list(rows[0]["pairs_per_second"])
    batched = {r["backend"]: r for r in rows if r["batch"] > 1}
    lines = [
        "| backend | preset | EPE RubberWhale (px) | Fl-all RubberWhale | EPE synthetic (px) | Fl-all synthetic | "
        + " | ".join(f"pairs/s per core at {size.replace('x', '×')}" for size in sizes)
        + " |",
        "|---|---|---|---|---|---|" + "---|" * len(sizes),
    ]
    for row in rows:
        if row["batch"] > 1:
            continue
        preset = f"**{row['preset']}** (default)" if row["default"] else row["preset"]
        if row["backend"] == "raft":
            preset += f", {row['params']['iterations']} iterations"
        speeds = []
        for size in sizes:
            cell = f"{row['pairs_per_second'][size]:.2f}"
            other = batched.get(row["backend"])
            if other is not None:
                cell += f" ({other['pairs_per_second'][size]:.2f} in batches of {other['batch']})"
            speeds.append(cell)
        cells = [row["backend"], preset, *_quality(row, "rubberwhale"), *_quality(row, "synthetic"), *speeds]
        lines.append("| " + " | ".join(cells) + " |")
    synthetic = data["synthetic"]
    width, height = synthetic["size"]
    lines += [
        "",
        f"RubberWhale: the real Middlebury pair (584×388). Synthetic: {synthetic['pairs']} pairs of "
        f"{synthetic['drives']} drives at {width}×{height} (`bevmod synth --write-flow`, seed {synthetic['seed']}), "
        f"against their exact flow on non-occluded pixels (zero flow: EPE {synthetic['zero_flow']['epe']:.2f} px, "
        f"Fl-all {synthetic['zero_flow']['fl_all']:.1f} %). Fl-all: the share of pixels wrong by more than 3 px and "
        f"5 % of the true flow. Speed: {data['speed']['how']}, over {data['speed']['pairs']} synthetic pairs "
        f"(resized for the smaller size). RAFT weights: `{data['weights']['file']}` "
        f"(sha256 `{data['weights']['sha256'][:12]}…`)."
        + (" The background study was running (at nice 19)." if data.get("background_study_running") else ""),
    ]
    cost = data.get("precision_cost")
    if cost:
        fp32, bf16 = cost["fp32"], cost["bf16"]
        text = (
            f"RAFT in bf16 (autocast) instead of fp32: EPE {bf16['rubberwhale']['epe']:.3f} instead of "
            f"{fp32['rubberwhale']['epe']:.3f} px on RubberWhale"
        )
        if "synthetic" in fp32:
            text += (
                f", {bf16['synthetic']['epe']:.3f} instead of {fp32['synthetic']['epe']:.3f} px on the first "
                f"{cost['synthetic_pairs']} synthetic pairs"
            )
        lines += ["", text + "."]
    lines += ["", stamp(data["bevmod_version"], data["date"], data.get("cpu") or data["machine"], data["command"])]
    return "\n".join(lines) + "\n"
