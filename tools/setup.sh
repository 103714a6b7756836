#!/usr/bin/env bash
# Set-up shared by tools/demo.sh and tools/test.sh, meant to be sourced or run:
# installs the missing Debian packages, creates .venv/ with the Python packages, and builds
# build/ (Release). Idempotent: a second run only checks and rebuilds what changed.
set -euo pipefail

PB4U_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$PB4U_ROOT"

APT_PACKAGES=(build-essential cmake ninja-build pkg-config git python3 python3-venv python3-dev
              libeigen3-dev libsuitesparse-dev libassimp-dev libhdf5-dev zlib1g-dev pybind11-dev catch2
              libcli11-dev libtinyobjloader-dev libnanoflann-dev libembree-dev libtomlplusplus-dev
              libopenblas0-openmp)   # OpenBLAS for CHOLMOD's dense kernels (Debian's default BLAS is the reference one)

say() { printf 'setup: %s\n' "$*"; }

install_system_packages() {
  local missing=()
  for pkg in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
  done
  if [ ${#missing[@]} -eq 0 ]; then
    say "system packages present"
    return
  fi
  say "installing ${missing[*]}"
  local sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
}

install_python_packages() {
  local venv="$PB4U_ROOT/.venv" stamp="$PB4U_ROOT/.venv/.pb4u-requirements"
  if [ ! -x "$venv/bin/python" ]; then
    say "creating .venv"
    /usr/bin/python3 -m venv "$venv"
  fi
  if ! cmp -s tools/requirements.txt "$stamp"; then
    say "installing Python packages (torch is large: a few minutes the first time)"
    "$venv/bin/python" -m pip install -q --upgrade pip
    "$venv/bin/python" -m pip install -q -r tools/requirements.txt
    cp tools/requirements.txt "$stamp"
  else
    say "Python packages present"
  fi
  # The checkout's package and the built extension are importable from .venv without reinstalling.
  local site
  site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
  printf '%s\n%s\n' "$PB4U_ROOT/python" "$PB4U_ROOT/build/python" > "$site/pb4u-checkout.pth"
}

build_project() {
  if [ ! -f build/CMakeCache.txt ]; then
    say "configuring build/"
    cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release -DPB4U_NATIVE=ON \
      -DPython_EXECUTABLE="$PB4U_ROOT/.venv/bin/python" >/dev/null
  fi
  say "building"
  cmake --build build --parallel "${PB4U_BUILD_JOBS:-$(nproc)}" | grep -vE '^\[[0-9]+/[0-9]+\]|lto-wrapper' || true
  test -x build/bin/pb4u_sim || { echo "setup: the build did not produce build/bin/pb4u_sim" >&2; exit 1; }
}

install_system_packages
install_python_packages
build_project
.venv/bin/python -c "import pb4u, pb4u_cpp" || { echo "setup: pb4u or pb4u_cpp does not import" >&2; exit 1; }
say "ready: build/bin/pb4u_sim, .venv/bin/python (import pb4u, pb4u_cpp)"
