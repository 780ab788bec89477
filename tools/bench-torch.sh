#!/usr/bin/env bash
# The PyTorch CPU side of the benchmarks (docs/PERFORMANCE.md): makes a
# virtual environment with torch from PyPI (several GB: PyPI's Linux wheel
# brings the CUDA libraries; only the CPU is used) and runs a reference:
#   tools/bench-torch.sh [sac] [args]   the SAC update (tools/sac_torch_bench.py)
#   tools/bench-torch.sh rssm [args]    the world model's training step
#                                       (tools/rssm_torch_bench.py)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${MM_BENCH_VENV:-$here/../target/bench-venv}"
script="sac_torch_bench.py"
case "${1:-}" in
    sac) shift ;;
    rssm) script="rssm_torch_bench.py"; shift ;;
esac
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet -r "$here/requirements-bench.txt"
fi
exec "$venv/bin/python" "$here/$script" "$@"
