#!/usr/bin/env bash
# Sets up (tools/setup.sh), builds, and simulates the shipped sample garment on the shipped walking
# body for 200 frames with the shipped default weights. The output lands in out/demo/.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/tools/setup.sh"
cd "$ROOT"
mkdir -p out/demo
echo "== pb4u_sim: assets/shirt.obj on assets/body.glb (its own 2 s walk, looped), 200 frames"
echo "   the shipped default, the network + 20 block descent sweeps a frame: about 0.4 s a frame on one thread"
# The shipped default: the network, then 20 block descent sweeps a frame (the weights' own
# --refine), with the divergence guard at its defaults.
build/bin/pb4u_sim --garment assets/shirt.obj --body assets/body.glb --body-motion skeleton --loop-motion \
  --frames 200 --out out/demo/shirt.pc2 --out out/demo/shirt.h5 --stats-json out/demo/stats.json
.venv/bin/python -m pb4u.preview --run out/demo/shirt.h5 --frames 0,30,100,200 --out out/demo/frames.png >/dev/null
echo "demo: wrote, in $ROOT/out/demo/:"
echo "  shirt.pc2 + shirt.obj  a point cache: in Blender import shirt.obj, add a Mesh Cache modifier on shirt.pc2"
echo "  shirt.h5               garment and body per frame, energies and timings"
echo "  frames.png             frames 0, 30, 100 and 200 drawn by python -m pb4u.preview"
echo "  stats.json             the run's summary"
