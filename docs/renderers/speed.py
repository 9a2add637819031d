"""The speed tables of docs/speed.md, from benchmarks/bench_speed.py's JSON (docs/results/speed.json).

``speed.inference``, ``speed.flow`` and ``speed.training`` render one table each; ``speed`` all of them.
"""

from __future__ import annotations

from typing import Any

from common import stamp

# The columns of the inference table, every path `bevmod eval` can be asked for, in this order.
COLUMNS = (
    ("torch", "fp32", "torch fp32 eager"),
    ("torch", "bf16", "torch bf16"),
    ("onnxruntime", "fp32", "ONNX Runtime fp32"),
    ("openvino", "fp32", "OpenVINO fp32"),
    ("openvino", "bf16", "OpenVINO bf16"),
    ("openvino", "int8", "OpenVINO int8"),
)


def render(data: dict[str, Any]) -> str:
    """Every table of the file, each with its closing line."""
    parts = [
        part(data) for part, key in ((inference, "defaults"), (flow, "flow"), (training, "training")) if data.get(key)
    ]
    return "\n\n".join(parts)


def inference(data: dict[str, Any]) -> str:
    return inference_table(data) + "\n\n" + closing(data)


def flow(data: dict[str, Any]) -> str:
    return flow_table(data["flow"]) + "\n\n" + closing(data)


def training(data: dict[str, Any]) -> str:
    return training_table(data["training"]) + "\n\n" + closing(data)


def inference_table(data: dict[str, Any]) -> str:
    header = ["size", "variant", "batch", *[name for _, _, name in COLUMNS], "default vs fp32 eager",
              "default / fastest that keeps the decisions"]  # fmt: skip
    lines = [row(header), row(["---"] * len(header))]
    for network in data["defaults"]:
        width, height = network["input_size"]
        for batch, goal in network["targets"].items():
            cells = []
            at = [p for p in network["paths"] if str(p["batch"]) == batch]
            for runtime, precision, _ in COLUMNS:
                entry = next((p for p in at if (p["runtime"], p["precision"]) == (runtime, precision)), None)
                if entry is None:
                    cells.append("—")
                    continue
                text = f"{entry['fps']:.1f}"
                cells.append(f"**{text}**" if entry["default"] else text)
            default = next(p for p in at if p["default"])
            share = f"{100 * goal['default_share_of_fastest']:.0f} %"
            if goal["fastest_keeping_decisions"] != goal["default"]:
                share += f" ({goal['fastest_keeping_decisions']})"
            lines.append(
                row(
                    [
                        f"`{network['size']}` {width}x{height}",
                        ", ".join(f"`{v}`" for v in network["variants"]),
                        batch,
                        *cells,
                        f"{default['vs_fp32_eager']:.2f}x",
                        share,
                    ]
                )
            )
    notes = sorted({f"{p['name']}: {p['note']}" for n in data["defaults"] for p in n["paths"] if p.get("note")})
    not_run = sorted({f"{name}: {why}" for n in data["defaults"] for name, why in n["not_run"].items()})
    text = [
        "Frames per second of the network alone (`Predictor.network`: inputs to probabilities, random weights); "
        "**bold**: the default, `--runtime auto --precision auto`. — : not run here, below.",
        "",
        *lines,
    ]
    if notes or not_run:
        text += ["", *[f"- {line}" for line in [*notes, *not_run]]]
    return "\n".join([*text, "", target_summary(data["defaults"])])


def target_summary(networks: list[dict[str, Any]]) -> str:
    """How many rows the default is within 90 % of the fastest path that keeps the decisions, against one fp32
    runtime taken everywhere."""
    rows = [(n, batch, goal) for n in networks for batch, goal in n["targets"].items()]
    within = sum(goal["within_10_percent"] for _, _, goal in rows)
    fastest = sum(goal["default"] == goal["fastest_keeping_decisions"] for _, _, goal in rows)
    n, batch, least = min(rows, key=lambda r: r[2]["default_share_of_fastest"])
    always = []
    for runtime, _, name in (c for c in COLUMNS if c[1] == "fp32"):
        count = 0
        for network, b, goal in rows:
            entry = next((p for p in network["paths"] if str(p["batch"]) == b and p["name"] == f"{runtime} fp32"), None)
            count += entry is not None and entry["fps"] >= 0.9 * goal["fastest_keeping_decisions_fps"]
        always.append(f"{name} {count}")
    return (
        f"The default is within 90 % of the fastest path that keeps the decisions in {within} of the {len(rows)} "
        f"rows (the least {100 * least['default_share_of_fastest']:.0f} %, `{n['size']}` "
        f"{', '.join(f'`{v}`' for v in n['variants'])} at batch {batch}) and the fastest of them in {fastest}; one "
        f"runtime taken everywhere would be within 90 % in: {', '.join(always)}."
    )


def flow_table(flow: dict[str, Any]) -> str:
    width, height = flow["size"]
    lines = [
        f"`bevmod flow`, one worker process, {width}x{height}, {flow['pairs']} pairs: the bare DIS call "
        f"{flow['bare_dis_ms']:.0f} ms ({flow['bare_fps']:.1f} pairs/s), the stage {flow['stage_steady_ms']:.0f} ms "
        f"({flow['stage_fps']:.1f} pairs/s) once its worker runs. CPU time of each step for one frame, one thread:",
        "",
        row(["step", "CPU ms per frame"]),
        row(["---", "---"]),
    ]
    lines += [row([name, f"{ms:.1f}"]) for name, ms in flow["steps_cpu_ms"].items()]
    return "\n".join(lines)


def training_table(training: list[dict[str, Any]]) -> str:
    lines = [row(["`tiny` training step, batch 4", "how", "ms", "samples/s", "vs fp32 NCHW"]), row(["---"] * 5)]
    lines += [
        row([f"`{t['variant']}`", t["how"], f"{t['ms']:.0f}", f"{t['samples_per_s']:.1f}", f"{t['vs_fp32_nchw']:.2f}x"])
        for t in training
    ]
    return "\n".join(lines)


def closing(data: dict[str, Any]) -> str:
    m = data["machine"]
    vector = "AVX512" if any(f.startswith("avx512") for f in m["flags"]) else "AVX2" if "avx2" in m["flags"] else "SSE"
    bf16 = "bf16 native" if m["bf16_native"] else "no bf16"
    machine = f"{m['cores']} cores of an {m['cpu']} ({vector}, {bf16}), torch {m['versions']['torch']}"
    if m["versions"].get("openvino"):
        machine += f", OpenVINO {m['versions']['openvino']}"
    study = data["background_study"]
    beside = "the background study running at nice 19" if any(study.values()) else "no background study"
    load = data["load_average"]
    machine += (f", {beside}, load {load['at_start'][0]:.1f} at the start and {load['at_end'][0]:.1f} at the end, "
                f"{data['seconds'] / 60:.0f} minutes")  # fmt: skip
    return stamp(data["code"]["version"], data["created_utc"], machine, data["command"])


def row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def precision(data: dict[str, Any]) -> str:
    """The precision table of an eval report (report.json, PR curves left out): the default beside torch fp32."""
    meta = data["meta"]
    lines = [
        row(["checkpoint", "runtime, precision", "flip averaged", "threshold", "mIoU", "moving IoU", "static IoU",
             "max \\|Δp\\| from the first row"]),
        row(["---"] * 8),
    ]  # fmt: skip
    for name, result in data["checkpoints"].items():
        for score in result["precisions"]:
            lines.append(
                row(
                    [
                        f"`{name}`",
                        f"{score['runtime']} {score['precision']}",
                        "yes" if score["flip_average"] else "no",
                        f"{score['threshold']:g}",
                        pct(score["mean_iou_moving_static"]),
                        pct(score["moving_iou"]),
                        pct(score["static_iou"]),
                        f"{score['max_probability_difference']:.1e}",
                    ]
                )
            )
        speed = result["speed"]
        lines += ["", f"`{name}` ran in {speed['runtime']} {speed['precision']}: {speed['runtime_why']}."]
    frames = meta["frames"]
    lines += ["", f"IoUs in %, over {frames['evaluated']} frames of {', '.join(frames['drives'])}."]
    version = meta["code"]["version"]
    return "\n".join(lines) + "\n\n" + stamp(version, meta["created_utc"], meta["device"]["name"], meta["command"])


def install(data: dict[str, Any]) -> str:
    """What the `bevmod` command's exported runtimes add to a fresh virtual environment (benchmarks/bench_install.py)."""
    base, full = data["without"], data["with"]
    lines = [
        row(["install", "size of the environment", "minutes"]),
        row(["---"] * 3),
        row(["torch, every bevmod package and the command, without ONNX Runtime and OpenVINO", f"{base['mib']:,} MiB",
             f"{base['seconds'] / 60:.1f}"]),
        row(["then the command's dependency `bevmod-model[onnx,openvino]`", f"+{full['mib'] - base['mib']:,} MiB",
             f"+{(full['seconds'] - base['seconds']) / 60:.1f}"]),
    ]  # fmt: skip
    shown = {name: size for name, size in data["added_packages"].items() if size >= 0.5}
    added = ", ".join(f"{name} {size:,.1f} MiB" for name, size in shown.items())
    parts = data["base_parts_mib"]
    of_base = f"torch {parts['torch']:,} MiB" + (f" and the CUDA libraries it pulls in {parts['nvidia']:,} MiB"
                                                  if parts["nvidia"] else " (its CPU build)")  # fmt: skip
    lines += ["", f"What it adds: {added} (and packages under 0.5 MiB). Of the environment without it: {of_base}."]
    return "\n".join(lines) + "\n\n" + stamp(data["version"], data["date"], data["machine"], data["command"])


def pct(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}"
