#!/usr/bin/env bash
# Runs the test suite under AddressSanitizer (with LeakSanitizer for the C++ tests) and
# UndefinedBehaviorSanitizer: every C++ test of build-asan/ (ctest), then the Python tests against
# the sanitized pb4u_cpp and pb4u_sim (the sanitizer runtimes preloaded into Python). Not part of CI:
# the instrumented build and run take about half an hour on 2 cores.
#
#   tools/sanitize.sh [pytest arguments, default: all of tests/python]
#
# Any sanitizer report stops the failing test with a non-zero exit (-fno-sanitize-recover=all,
# halt_on_error=1). Writes the counts to docs/sanitizers.json; tools/stability.py --render copies
# them into docs/STABILITY.md. The allocation-counting test is left out: ASan owns malloc.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash tools/setup.sh >/dev/null

echo "== building build-asan (GCC, -fsanitize=address,undefined)"
if [ ! -f build-asan/CMakeCache.txt ]; then
  cmake -S . -B build-asan -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DPB4U_NATIVE=ON \
    -DPB4U_SANITIZE=address,undefined -DPython_EXECUTABLE="$ROOT/.venv/bin/python" >/dev/null
fi
cmake --build build-asan --parallel "$(nproc)" | grep -vE '^\[[0-9]+/[0-9]+\]|lto-wrapper' || true

LOG="$ROOT/out/sanitize"
mkdir -p "$LOG"
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
started=$(date +%s)

echo "== C++ tests (ctest) under ASan + LSan + UBSan"
set +e
ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 ctest --test-dir build-asan --output-on-failure -j1 >"$LOG/ctest.txt" 2>&1
ctest_rc=$?
set -e
ctest_summary=$(grep -E 'tests passed|tests failed' "$LOG/ctest.txt" | tail -1)
echo "   $ctest_summary"

echo "== Python tests under ASan + UBSan (preloaded)"
ASAN_LIB="$(gcc -print-file-name=libasan.so)"
UBSAN_LIB="$(gcc -print-file-name=libubsan.so)"
set +e
# Python and torch keep memory until exit on purpose: leak checking is off here, on in ctest.
PB4U_BUILD_DIR="$ROOT/build-asan" PYTHONPATH="$ROOT/build-asan/python:$ROOT/python" \
  LD_PRELOAD="$ASAN_LIB:$UBSAN_LIB" ASAN_OPTIONS=detect_leaks=0:abort_on_error=1:detect_odr_violation=0 \
  .venv/bin/python -m pytest -q -p no:cacheprovider "${@:-tests/python}" >"$LOG/pytest.txt" 2>&1
pytest_rc=$?
set -e
pytest_summary=$(grep -E '[0-9]+ (passed|failed)' "$LOG/pytest.txt" | tail -1)
echo "   $pytest_summary"

reports=$(cat "$LOG/ctest.txt" "$LOG/pytest.txt" | grep -cE 'ERROR: AddressSanitizer|ERROR: LeakSanitizer|runtime error:' || true)
minutes=$(( ($(date +%s) - started) / 60 ))
json_escape() { sed 's/"/\\"/g'; }
{
  echo "{\"date\": \"$(date -u +%F)\", \"machine\": \"$(uname -m), $(nproc) cores\", \"command\": \"tools/sanitize.sh\","
  echo " \"notes\": \"GCC $(gcc -dumpversion) with -fsanitize=address,undefined -fno-sanitize-recover=all; $minutes min. Sanitizer reports in the logs: $reports.\","
  echo " \"rows\": ["
  echo "  {\"suite\": \"C++ (ctest, ASan+LSan+UBSan)\", \"result\": \"$(echo "$ctest_summary" | json_escape)\", \"exit\": $ctest_rc},"
  echo "  {\"suite\": \"Python (pytest, ASan+UBSan preloaded)\", \"result\": \"$(echo "$pytest_summary" | json_escape)\", \"exit\": $pytest_rc}"
  echo " ]}"
} > docs/sanitizers.json.tmp && mv docs/sanitizers.json.tmp docs/sanitizers.json
[ -f docs/stability.json ] && .venv/bin/python tools/stability.py --render
echo "sanitize: $reports sanitizer reports; logs in $LOG; wrote docs/sanitizers.json"
[ "$ctest_rc" -eq 0 ] && [ "$pytest_rc" -eq 0 ] && [ "$reports" -eq 0 ]
