#!/usr/bin/env bash
# The PyTorch CPU side of the SAC benchmarks (docs/PERFORMANCE.md): makes a
# virtual environment with torch from PyPI (several GB: PyPI's Linux wheel
# brings the CUDA libraries; only the CPU is used) and runs the reference.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${MM_BENCH_VENV:-$here/../target/bench-venv}"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet -r "$here/requirements-bench.txt"
fi
exec "$venv/bin/python" "$here/sac_torch_bench.py" "$@"
