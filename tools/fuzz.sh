#!/usr/bin/env bash
# Fuzzes the readers of untrusted files with libFuzzer under AddressSanitizer and
# UndefinedBehaviorSanitizer: meshes (OBJ; PLY and STL through assimp), weight files (HDF5), scene
# files (TOML) and point caches (PC2), each for a fixed budget. Not part of CI.
#
#   tools/fuzz.sh [seconds per target, default 300]
#
# Builds build-fuzz/ with clang-14 (installs clang-14 and libclang-rt-14-dev when missing), seeds
# each target from small valid files, and writes the counts (runs, corpus size, crashes, leaks,
# timeouts) to docs/fuzz.json; tools/stability.py --render copies them into docs/STABILITY.md.
# Crash inputs stay in out/fuzz/<target>/ (crash-*, leak-*, timeout-*) to be turned into tests.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BUDGET="${1:-300}"
cd "$ROOT"

if ! command -v clang++-14 >/dev/null || ! ls /usr/lib/llvm-14/lib/clang/*/lib/linux/libclang_rt.fuzzer-x86_64.a >/dev/null 2>&1; then
  echo "== installing clang-14 and its fuzzer runtime"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q clang-14 libclang-rt-14-dev >/dev/null
fi
bash tools/setup.sh >/dev/null   # the Python environment that writes the seeds

echo "== building build-fuzz (clang-14, libFuzzer, ASan + UBSan)"
CC=clang-14 CXX=clang++-14 cmake -S . -B build-fuzz -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DPB4U_FUZZ=ON \
  -DPB4U_SANITIZE=address,undefined -DPB4U_USE_OPENMP=OFF -DPB4U_BUILD_PYTHON=OFF -DPB4U_BUILD_TESTS=OFF \
  -DPB4U_BUILD_TOOLS=OFF -DPB4U_SHARED=OFF >/dev/null
cmake --build build-fuzz --parallel "$(nproc)" | grep -vE '^\[[0-9]+/[0-9]+\]' || true

WORK="$ROOT/out/fuzz"
mkdir -p "$WORK"
echo "== seeds"
.venv/bin/python - "$WORK" <<'EOF'
import sys
from pathlib import Path
import numpy as np
import pb4u_cpp
work = Path(sys.argv[1])
v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
f = np.array([[0, 1, 2], [1, 3, 2]], np.int32)
for name in ("mesh_obj", "mesh_ply", "mesh_stl", "weights", "weights_sealed", "scene", "pc2"):
    (work / name / "seeds").mkdir(parents=True, exist_ok=True)
pb4u_cpp.save_obj(str(work / "mesh_obj/seeds/quad.obj"), v, f)
(work / "mesh_obj/seeds/texture.obj").write_text(
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1\ng part\nf -3 -2 -1\n")
(work / "mesh_ply/seeds/quad.ply").write_text(
    "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
    "element face 2\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1 2\n3 1 3 2\n")
(work / "mesh_stl/seeds/tri.stl").write_text(
    "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid t\n")
sealed = Path("tests/data/tiny_weights.h5").read_bytes()
(work / "weights/seeds/tiny_sealed.h5").write_bytes(sealed)
(work / "weights/seeds/tiny_unsealed.h5").write_bytes(sealed[512:])
(work / "weights_sealed/seeds/tiny.h5").write_bytes(sealed[512:])   # the harness seals each input
(work / "scene/seeds/scene.toml").write_text(Path("assets/scene.toml").read_text())
pb4u_cpp.write_pc2(str(work / "pc2/seeds/two.pc2"), np.stack([v, v + 0.1]).astype(np.float32), 0.0, 1.0)
EOF

# assimp 5.2 leaks 1-3 KB on some malformed ASCII STL files (allocated and lost inside libassimp,
# found by an earlier run of this script); suppressed so that the budget looks for other findings.
printf 'leak:libassimp.so\n' > "$WORK/lsan.supp"
export LSAN_OPTIONS="suppressions=$WORK/lsan.supp:print_suppressions=0"

rows=()
fuzz() {   # name binary [mesh extension] [1: the harness seals each weight input]
  local name="$1" binary="$2" ext="${3:-}" seal="${4:-}"
  local dir="$WORK/$name"
  mkdir -p "$dir/corpus" "$dir/previous"
  # findings of an earlier run move aside: the counts below are this run's
  find "$dir" -maxdepth 1 -type f \( -name 'crash-*' -o -name 'leak-*' -o -name 'timeout-*' -o -name 'oom-*' \) \
    -exec mv -t "$dir/previous" {} +
  echo "== fuzzing $name for ${BUDGET} s"
  ( cd "$dir" && if [ -n "$seal" ]; then export PB4U_FUZZ_SEAL=1; fi && PB4U_FUZZ_MESH_EXT="$ext" ASAN_OPTIONS=detect_leaks=1:abort_on_error=0 \
      UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
      "$ROOT/build-fuzz/bin/$binary" -max_total_time="$BUDGET" -timeout=20 -rss_limit_mb=4096 -max_len=65536 \
      -print_final_stats=1 -fork=1 -ignore_crashes=1 corpus seeds > log.txt 2>&1 ) || true
  local runs crashes leaks timeouts corpus
  # fork mode prints "#<inputs>: cov: ..." lines; the last one counts every input run
  runs=$(grep -oE '^#[0-9]+' "$dir/log.txt" | tail -1 | tr -d '#' || true)
  runs=${runs:-0}
  crashes=$(ls "$dir" | grep -c '^crash-' || true)
  leaks=$(ls "$dir" | grep -c '^leak-' || true)
  timeouts=$(ls "$dir" | grep -c '^timeout-' || true)
  corpus=$(ls "$dir/corpus" | wc -l)
  echo "   $name: $runs inputs, corpus $corpus, crashes $crashes, leaks $leaks, timeouts $timeouts"
  rows+=("{\"target\": \"$name\", \"seconds\": $BUDGET, \"inputs\": $runs, \"corpus\": $corpus, \"crashes\": $crashes, \"leaks\": $leaks, \"timeouts\": $timeouts}")
}
fuzz mesh_obj pb4u_fuzz_mesh .obj
fuzz mesh_ply pb4u_fuzz_mesh .ply
fuzz mesh_stl pb4u_fuzz_mesh .stl
fuzz weights pb4u_fuzz_weights
fuzz weights_sealed pb4u_fuzz_weights "" 1
fuzz scene pb4u_fuzz_scene
fuzz pc2 pb4u_fuzz_pc2

{
  echo "{\"date\": \"$(date -u +%F)\", \"machine\": \"$(uname -m), $(nproc) cores\", \"command\": \"tools/fuzz.sh $BUDGET\","
  echo " \"notes\": \"libFuzzer (clang 14) with AddressSanitizer, LeakSanitizer and UndefinedBehaviorSanitizer; one input is one file read by the reader under test; a pb4u::Error is the expected answer to a bad input. Leaks inside libassimp are suppressed (assimp 5.2 loses 1-3 KB on some malformed ASCII STL files). PLY is read by pb4u's own reader (assimp 5.2's looped, aborted and read out of bounds on malformed files). The weights row is the file as a user hands it over: without a valid seal it is refused before libhdf5 parses it. The weights_sealed row seals each input in the harness, so libhdf5 1.10.8 parses crafted content: its findings are inside libhdf5 (heap overflows in H5HG_read reading variable-length attributes, faults in H5O__msg_iterate_real under H5Aexists, a 92 TB request in H5C_protect, leaks) and show that a deliberately crafted weight file with a valid seal can still crash it (the seal stops damage, not malice). Earlier findings, fixed and kept as tests: PLY files on which assimp looped without end, aborted or read out of bounds (tests/cpp/mesh_test.cpp), and weight files that reached undefined behaviour, a 10^16-float allocation or a 1.6 GB HDF5 allocation in pb4u's reader (refused; tests/python/test_bad_input.py).\","
  echo " \"rows\": ["
  for i in "${!rows[@]}"; do
    sep=","; [ "$i" -eq $((${#rows[@]} - 1)) ] && sep=""
    echo "  ${rows[$i]}$sep"
  done
  echo " ]}"
} > docs/fuzz.json.tmp && mv docs/fuzz.json.tmp docs/fuzz.json
[ -f docs/stability.json ] && .venv/bin/python tools/stability.py --render
echo "fuzz: wrote docs/fuzz.json; inputs and findings in $WORK"
