#!/usr/bin/env bash
# On the GPU machine (the device tool's run, after benchmarks/gpu_prepare.sh here): install the carried wheels,
# put the packages' sources on the path, and run benchmarks/gpu_check.py; its JSON and logs land in $OUT.
set -uo pipefail
cd "$(dirname "$0")/.."
python -m pip install --quiet --no-index --no-deps --find-links .gpu/wheels mcap mcap-protobuf-support \
    foxglove-schemas-protobuf zstandard lz4 pytorch-ranger
PYTHONPATH="$(printf '%s:' "$PWD"/packages/*/src "$PWD"/cli/src)$PWD"
export PYTHONPATH
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
weights=()
[ -f .gpu/raft-small.pth ] && weights=(--raft-weights .gpu/raft-small.pth)
out="${OUT:-gpu-check}"
timeout 500 python -m benchmarks.gpu_check --out "$out/work" "${weights[@]}"
status=$?
cp "$out/work/gpu.json" "$out/gpu.json" 2>/dev/null
tar -czf "$out/logs.tar.gz" -C "$out/work" $(cd "$out/work" && ls *.log) 2>/dev/null
rm -rf "$out/work"  # only the JSON and the logs come back
exit $status
