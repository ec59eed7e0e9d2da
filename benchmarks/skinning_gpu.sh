#!/usr/bin/env bash
# One device visit for the skinning engine: the CUDA benchmark, then the tests that need CUDA,
# logged into $OUT (bench.txt, tests.txt, gpu.txt). Needs the warp 1.5.1 wheel and the pytest
# wheels in .whl/ (bash ../shared/gpu/warp-wheel.sh 1.5.1 .whl; pip download pytest pluggy
# iniconfig packaging -d .whl), carried with the run (carry: [".whl"]):
#   bash benchmarks/skinning_gpu.sh
# The repository is not installed there, so the package is assembled under /tmp/pkg
# (kernels/ -> splatrig/kernels, as pyproject's package-dir does) and run from that copy.
set -euo pipefail
export PYTHONUNBUFFERED=1
out=${OUT:-/tmp/out}
mkdir -p "$out"
repo=$(pwd)
python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl
rm -rf /tmp/pkg && mkdir -p /tmp/pkg
cp -r splatrig tests /tmp/pkg/ && cp -r kernels /tmp/pkg/splatrig/kernels && cp -r viewer /tmp/pkg/splatrig/viewer
export PYTHONPATH=/tmp/pkg:/tmp/site
nvidia-smi --query-gpu=name,memory.total,clocks.max.memory,driver_version --format=csv | tee "$out/gpu.txt"
cd /tmp/pkg
timeout 300 python3 "$repo/benchmarks/skinning.py" --devices cuda --samples 7 2>&1 | tee "$out/bench.txt"
timeout 200 python3 -m pytest -q -p no:cacheprovider tests/test_skinning.py -k cuda 2>&1 | tail -25 | tee "$out/tests.txt"
