#!/usr/bin/env bash
# Sets up (tools/setup.sh), builds, and simulates the shipped sample garment on the shipped walking
# body for 200 frames with the shipped default weights. The output lands in out/demo/.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/tools/setup.sh"
cd "$ROOT"
mkdir -p out/demo
echo "== pb4u_sim: assets/shirt.obj on assets/body.glb (its own 2 s walk, looped), 200 frames"
build/bin/pb4u_sim --garment assets/shirt.obj --body assets/body.glb --body-motion skeleton --loop-motion \
  --frames 200 --out out/demo/shirt.pc2 --stats-json out/demo/stats.json
echo "demo: wrote $ROOT/out/demo/shirt.pc2 (a point cache: in Blender import out/demo/shirt.obj and add a"
echo "      Mesh Cache modifier on shirt.pc2), and the run's summary $ROOT/out/demo/stats.json"
