"""The GPU path, end to end, in one short run: what a user who trains on a GPU does first, timed, into one JSON file.

    python -m benchmarks.gpu_check --out gpu/                       # on a machine with a CUDA GPU (a few minutes)
    python -m benchmarks.gpu_check --out gpu/ --device cpu --preset tiny --size 320x96 --drives 3 --frames 6
                                                                    # the same steps on a CPU, to check the script

Steps, each recorded with its status, seconds and figures in OUT/gpu.json (rewritten after every step, so a run cut
short keeps what it finished), its output in OUT/<step>.log:

1. ``tests``: the tests marked ``gpu`` (their CUDA branches; skipped where there is no GPU);
2. ``data``: synthetic drives at ``--size``, labelled and their flow cached (`bevmod synth`, `label`, `flow`);
3. ``train``: `bevmod_train.train` of ``--preset`` at ``--size`` for one epoch of two, interrupted there;
4. ``resume``: `bevmod train --resume` finishes the second epoch;
5. ``ddp``: `torchrun --nproc-per-node 1 -m bevmod_cli train` for one epoch (NCCL on CUDA);
6. ``eval``: `bevmod eval` of the run's best.pt on the device;
7. ``gpu_model``: `benchmarks.gpu_model` (every variant, batch 1 and 16, fp32, bf16, channels-last, torch.compile);
8. ``raft``: `bevmod flow --backend raft` on the device, fp32 and bf16, where ``--raft-weights`` is given.

docs/speed.md's GPU table is rendered from the JSON (copy it to docs/results/gpu.json).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from benchmarks.common import machine
from bevmod_core.progress import NullProgress
from bevmod_train import configure, train

CLI = [sys.executable, "-m", "bevmod_cli"]
ROOT = Path(__file__).resolve().parents[1]


class _StopAfterFirstEpoch(NullProgress):
    """Interrupts the run as its second epoch starts, as Ctrl-C would: state.pt holds the first."""

    def start(self, key: str, description: str, total: int | None) -> None:
        if key == "epoch 2":
            raise KeyboardInterrupt


class Check:
    def __init__(self, out: Path, args: argparse.Namespace):
        self.out, self.args = out, args
        name = torch.cuda.get_device_name() if torch.cuda.is_available() else "no CUDA device"
        self.record: dict[str, Any] = {
            "machine": machine(),
            "gpu": name,
            "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        }
        self.record["steps"] = {}

    def step(self, name: str, work: Callable[[], dict[str, Any]]) -> None:
        """Run one step; a failure is recorded with its message and the next step still runs."""
        started = time.perf_counter()
        print(f"== {name}", flush=True)
        try:
            figures, status = work(), "ok"
        except Exception as exc:
            figures, status = {"error": f"{type(exc).__name__}: {exc}"[-2000:]}, "failed"
        self.record["steps"][name] = {"status": status, "seconds": round(time.perf_counter() - started, 1), **figures}
        print(f"   {status} in {self.record['steps'][name]['seconds']} s: {figures}", flush=True)
        (self.out / "gpu.json").write_text(json.dumps(self.record, indent=1))

    def command(self, name: str, args: list[str], env: dict[str, str] | None = None) -> str:
        """Run a command with its output in OUT/<name>.log; a non-zero exit raises with the log's tail."""
        result = subprocess.run(args, capture_output=True, text=True, env={**os.environ, **(env or {})})
        text = result.stdout + result.stderr
        (self.out / f"{name}.log").write_text(text)
        if result.returncode != 0:
            raise RuntimeError(f"exit {result.returncode}: {text[-1500:]}")
        return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--size", default="1242x375", help="image and network input size WIDTHxHEIGHT")
    parser.add_argument("--drives", type=int, default=8, help="synthetic drives (the last validates)")
    parser.add_argument("--frames", type=int, default=40, help="frames per drive")
    parser.add_argument("--raft-weights", type=Path, help="a RAFT weights file for the flow step")
    parser.add_argument("--gpu-model-budget", type=float, default=150.0, help="seconds for benchmarks.gpu_model")
    args = parser.parse_args()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    check = Check(out, args)
    width, height = (int(n) for n in args.size.split("x"))
    kitti, labels, flow = out / "kitti", out / "labels.mcap", out / "flow.h5"
    workers = str(os.cpu_count() or 1)
    last_drive = f"*_{args.drives:04d}_sync"

    def tests() -> dict[str, Any]:
        # Only the modules that hold gpu tests: the others' test extras (jsonschema, pykitti) need not be installed.
        found = [
            p for folder in ("packages/*/tests", "cli/tests", "tests") for p in ROOT.glob(f"{folder}/**/test_*.py")
        ]
        modules = sorted(str(p) for p in found if "pytest.mark.gpu" in p.read_text())
        result = subprocess.run([sys.executable, "-m", "pytest", "-m", "gpu", *modules, "-q", "-p", "no:cacheprovider"],
                                capture_output=True, text=True, cwd=ROOT)  # fmt: skip
        (out / "tests.log").write_text(result.stdout + result.stderr)
        summary = (result.stdout.strip().splitlines() or [""])[-1]
        if result.returncode not in (0, 5):  # 5: none collected
            raise RuntimeError(summary)
        return {"summary": summary}

    def data() -> dict[str, Any]:
        check.command("synth", [*CLI, "synth", str(kitti), "--drives", str(args.drives), "--frames", str(args.frames),
                                "--size", args.size, "--workers", workers])  # fmt: skip
        check.command("label", [*CLI, "label", str(kitti), "--out", str(labels), "--workers", workers])
        check.command("flow", [*CLI, "flow", str(labels), "--out", str(flow), "--workers", workers])
        return {"frames": args.drives * args.frames}

    def run_config(epochs: int) -> dict[str, Any]:
        return {"preset": args.preset, "epochs": epochs, "val_drives": [last_drive], "device": args.device,
                "model": {"input_size": [width, height]}}  # fmt: skip

    def train_first_epoch() -> dict[str, Any]:
        if torch.cuda.is_available():
            torch.cuda.reset_peak_memory_stats()
        config = configure(run_config(2))
        with contextlib.suppress(KeyboardInterrupt):
            train(labels, flow, out / "run", config, _StopAfterFirstEpoch())
        return {**_epochs(out / "run"), "max_gpu_memory_gib": _peak_memory()}

    def resume() -> dict[str, Any]:
        check.command("resume", [*CLI, "train", str(labels), str(flow), "--resume", str(out / "run")])
        return _epochs(out / "run")

    def ddp() -> dict[str, Any]:
        sets = [f"--set={k}={json.dumps(v)}" for k, v in run_config(1).items() if k != "model"]
        sets.append(f"--set=model.input_size=[{width}, {height}]")
        check.command("ddp", [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "1", "-m",
                              "bevmod_cli", "train", str(labels), str(flow), "--out", str(out / "ddp"), *sets])  # fmt: skip
        return _epochs(out / "ddp")

    def evaluate() -> dict[str, Any]:
        check.command("eval", [*CLI, "eval", str(out / "run" / "best.pt"), "--labels", str(labels), "--flow",
                               str(flow), "--out", str(out / "report"), "--device", args.device, "--drives",
                               last_drive])  # fmt: skip
        report = json.loads((out / "report" / "report.json").read_text())
        row = report["comparison"][0]
        return {"fps_model": row["fps_model"], "fps_pipeline": row["fps_pipeline"], "moving_iou": row["moving_iou"]}

    def gpu_model() -> dict[str, Any]:
        extra = [] if args.device == "cuda" else ["--dry-run"]
        text = check.command("gpu_model", [sys.executable, "-m", "benchmarks.gpu_model", "--budget",
                                           str(args.gpu_model_budget), *extra])  # fmt: skip
        return {"table": [line for line in text.splitlines() if line.startswith("|")]}

    def raft() -> dict[str, Any]:
        figures = {}
        for precision in ("fp32", "bf16"):
            started = time.perf_counter()
            check.command(f"raft-{precision}", [*CLI, "flow", str(labels), "--out", str(out / f"raft-{precision}.h5"),
                                                "--backend", "raft", "--weights", str(args.raft_weights), "--device",
                                                args.device, "--precision", precision, "--workers", "1"])  # fmt: skip
            pairs = args.drives * (args.frames - 1)
            figures[f"pairs_per_s_{precision}"] = round(pairs / (time.perf_counter() - started), 1)
        return figures

    check.step("tests", tests)
    check.step("data", data)
    check.step("train", train_first_epoch)
    check.step("resume", resume)
    check.step("ddp", ddp)
    check.step("eval", evaluate)
    check.step("gpu_model", gpu_model)
    if args.raft_weights is not None:
        check.step("raft", raft)
    failed = [name for name, step in check.record["steps"].items() if step["status"] != "ok"]
    print(f"{len(check.record['steps']) - len(failed)} passed, {len(failed)} failed: {out / 'gpu.json'}")
    sys.exit(1 if failed else 0)


def _epochs(run: Path) -> dict[str, Any]:
    """The epochs a run folder's metrics hold, with their training samples per second."""
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return {"epochs": len(rows), "samples_per_s": [round(r["samples_per_s"], 1) for r in rows]}


def _peak_memory() -> float | None:
    return round(torch.cuda.max_memory_allocated() / 2**30, 2) if torch.cuda.is_available() else None


if __name__ == "__main__":
    main()
