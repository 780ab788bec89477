#!/usr/bin/env bash
# Builds the `sgmm` Python package into a venv of its own and runs its
# tests: `bash python/test.sh` from anywhere. The venv is
# `target/python-venv` (override with SGMM_VENV); PyPI is the only network
# it needs. Exits non-zero when a test fails or when no test was collected.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="${SGMM_VENV:-$root/target/python-venv}"
python="${PYTHON:-python3}"

if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$root/python/requirements-test.txt"
# maturin builds the extension in release mode (the tests step thousands of
# episodes) and installs the package into the venv.
(cd "$root/python" && VIRTUAL_ENV="$venv" PATH="$venv/bin:$PATH" maturin develop --release --quiet)

set +e
(cd "$root/python" && "$venv/bin/python" -m pytest -q tests)
status=$?
set -e
if [ "$status" -eq 5 ]; then
  echo "python/test.sh: pytest collected no tests (exit 5): that is a failure here" >&2
  exit 1
fi
exit "$status"
