#!/usr/bin/env bash
# Sets up (tools/setup.sh), builds, and runs pb4u_sim on the shipped sample garment and body.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/tools/setup.sh"
cd "$ROOT"
echo "== pb4u_sim on assets/shirt.obj and assets/body.obj"
build/bin/pb4u_sim --garment assets/shirt.obj --body assets/body.obj
echo "demo: the engine is not built yet, so pb4u_sim only read the meshes: no output file was written."
