#!/usr/bin/env bash
# Sets up (tools/setup.sh), builds, then runs every C++ test (ctest) and Python test (pytest).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/tools/setup.sh"
cd "$ROOT"
status=0
echo "== C++ tests (ctest)"
ctest --test-dir build --output-on-failure || status=1
echo "== Python tests (pytest)"
.venv/bin/python -m pytest -q --durations=15 tests/python || status=1
exit $status
