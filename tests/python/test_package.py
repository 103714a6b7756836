"""The Python package: imports, version, and `pip install .` into a fresh environment."""
from __future__ import annotations

import os
import subprocess
import sys

import pb4u
import pb4u_cpp


def test_versions_agree():
    assert pb4u.__version__ == pb4u_cpp.__version__


def test_pip_install_builds_both_modules(root, tmp_path):
    """`pip install .` builds libpb4u into pb4u_cpp with scikit-build-core and installs pb4u."""
    target = tmp_path / "site"
    env = dict(os.environ, PIP_DISABLE_PIP_VERSION_CHECK="1", CMAKE_BUILD_PARALLEL_LEVEL="2")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-build-isolation", "--no-deps",
                    "--target", str(target), str(root)], check=True, env=env, timeout=1200)
    probe = ("import pb4u, pb4u_cpp; "
             "print(pb4u_cpp.__file__); print(pb4u.__file__); "
             "m = pb4u_cpp.load_mesh(pb4u.asset_path('shirt.obj')); print(m.num_vertices)")
    out = subprocess.run([sys.executable, "-S", "-c", probe], capture_output=True, text=True, check=True,
                         env=dict(os.environ, PYTHONPATH=str(target)), timeout=120).stdout.split()
    assert out[0].startswith(str(target)) and out[1].startswith(str(target))
    assert int(out[2]) > 0
