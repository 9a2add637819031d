#!/usr/bin/env bash
# Before the device check (benchmarks/gpu_check.sh), on this machine: what the GPU machine lacks and cannot download.
# The device image has torch, numpy, OpenCV, h5py, typer, rich, matplotlib and pytest (Python 3.12) but no MCAP
# libraries; it reaches no package registry (their own dependencies, protobuf and torch, are there: --no-deps). This puts their wheels and the RAFT weights in .gpu/ (git-ignored),
# which the device tool's run carries: run(command="bash benchmarks/gpu_check.sh", carry=[".gpu"], timeout_s=540).
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p .gpu/wheels
grep -qx '/.gpu/' .git/info/exclude 2>/dev/null || echo '/.gpu/' >> .git/info/exclude
python -m pip download --quiet --dest .gpu/wheels --only-binary=:all: --python-version 3.12 \
    --platform manylinux2014_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux_2_28_x86_64 --no-deps \
    mcap mcap-protobuf-support foxglove-schemas-protobuf zstandard lz4 pytorch-ranger
weights="${BEVMOD_SHARED:-../shared}/flow-weights/raft-small.pth"
[ -f "$weights" ] && cp "$weights" .gpu/raft-small.pth
du -sh .gpu
