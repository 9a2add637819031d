"""What the `bevmod` command's exported runtimes add to a fresh virtual environment, in size and minutes.

    python -m benchmarks.bench_install --json docs/results/speed-install.json

In a new virtual environment: torch 2.13.0 (the CPU build on these machines;
PyPI's CUDA build elsewhere), then every bevmod package and the command
without its own dependencies (``--no-deps ./cli``, so without ONNX Runtime,
OpenVINO and the exporter), then ``pip install ./cli``, which adds them. The
size of the environment after each step, the minutes of each, and the size of
each package the last step added. Packages come from pip's cache or its
indexes, so the minutes depend on the network and the cache more than on the
CPU.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.common import machine
from bevmod_core import __version__

ROOT = Path(__file__).resolve().parent.parent
LIBRARIES = ("core", "synth", "label", "flow", "model", "train", "eval", "pipeline")
TORCH = "torch==2.13.0"


def mib(path: Path) -> float:
    """Bytes under ``path`` (files only, links not followed), in MiB."""
    total = sum(f.stat().st_size for f in path.rglob("*") if f.is_file() and not f.is_symlink())
    return total / 2**20


def packages(site: Path) -> dict[str, float]:
    """MiB of each top-level entry of site-packages (a package folder, a module, a .dist-info)."""
    return {p.name: mib(p) if p.is_dir() else p.stat().st_size / 2**20 for p in site.iterdir()}


def timed_pip(python: Path, *args: str) -> float:
    started = time.perf_counter()
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", *args], check=True, cwd=ROOT)
    return time.perf_counter() - started


def measure(folder: Path) -> dict[str, Any]:
    subprocess.run([sys.executable, "-m", "venv", str(folder)], check=True)
    python = folder / "bin" / "python"
    site = Path(
        subprocess.run([str(python), "-c", "import site; print(site.getsitepackages()[0])"], check=True,
                       capture_output=True, text=True).stdout.strip()
    )  # fmt: skip
    torch_s = timed_pip(python, TORCH)
    base_s = torch_s + timed_pip(python, *[f"./packages/{name}" for name in LIBRARIES], "typer>=0.12", "rich>=13")
    base_s += timed_pip(python, "--no-deps", "./cli")
    before = packages(site)
    base_mib = mib(folder)
    with_s = timed_pip(python, "./cli")
    after = packages(site)
    added = {name: size for name, size in after.items() if name not in before and not name.endswith("-info")}
    return {
        "without": {"seconds": round(base_s, 1), "mib": round(base_mib)},
        "with": {"seconds": round(base_s + with_s, 1), "mib": round(mib(folder))},
        "added_packages": {name: round(size, 1) for name, size in sorted(added.items(), key=lambda kv: -kv[1])},
        "base_parts_mib": {name: round(before.get(name, 0.0)) for name in ("torch", "nvidia")},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="write the figures here (e.g. docs/results/speed-install.json)")
    args = parser.parse_args()
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bevmod-install-") as folder:
        figures = measure(Path(folder) / "venv")
    result = {
        "format": "bevmod.install-size/2",
        "version": __version__,
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": f"{machine()}; load {load:.1f} at the start, {os.getloadavg()[0]:.1f} at the end",
        "command": "python -m benchmarks.bench_install" + (f" --json {args.json}" if args.json else ""),
        **figures,
    }
    print(json.dumps(result, indent=1))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
