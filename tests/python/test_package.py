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
    # the packaging is under test here, and ctest checks the library: one translation unit per batch
    # of sources (CMake's unity build), unoptimised and without the release build's link-time
    # optimisation, the same code built in a fraction of the time
    quick = ["--config-settings=cmake.define.CMAKE_UNITY_BUILD=ON", "--config-settings=cmake.build-type=Debug",
             "--config-settings=cmake.define.CMAKE_CXX_FLAGS_DEBUG=-O0"]
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-build-isolation", "--no-deps", *quick,
                    "--target", str(target), str(root)], check=True, env=env, timeout=1200)
    probe = ("import pb4u, pb4u_cpp; "
             "print(pb4u_cpp.__file__); print(pb4u.__file__); "
             "m = pb4u_cpp.load_mesh(pb4u.asset_path('shirt.obj')); print(m.num_vertices)")
    out = subprocess.run([sys.executable, "-S", "-c", probe], capture_output=True, text=True, check=True,
                         env=dict(os.environ, PYTHONPATH=str(target)), timeout=120).stdout.split()
    assert out[0].startswith(str(target)) and out[1].startswith(str(target))
    assert int(out[2]) > 0


def test_each_shared_default_is_defined_once(root):
    """Friction 0.5 and the solver's collision weight 5e5 are written in include/pb4u/defaults.hpp
    only; C++, the bindings, the CLI's help and Python read them from there."""
    import re
    from pb4u import defaults
    assert defaults.FRICTION == pb4u_cpp.defaults.friction == 0.5
    assert defaults.SOLVER_COLLISION_WEIGHT == pb4u_cpp.defaults.solver_collision_weight == 5e5
    literal = re.compile(r"(\b5e5\b|\b5\.0e5\b|\b500000(\.0)?\b|friction\w*\"?\)?\s*[:=]\s*(float\s*=\s*)?0\.5\b"
                         r"|\"friction\":\s*0\.5\b)")
    found = []
    for folder in ("cpp", "include", "bindings", "python", "tools"):
        for path in (root / folder).rglob("*"):
            if path.suffix not in (".cpp", ".hpp", ".py") or path.name == "defaults.hpp":
                continue
            for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
                if literal.search(line):
                    found.append(f"{path.relative_to(root)}:{n}: {line.strip()}")
    assert not found, "defaults written again:\n" + "\n".join(found)
    from pb4u.physics import LossConfig
    from pb4u.train import TrainConfig
    assert LossConfig().friction == defaults.FRICTION
    assert TrainConfig().teacher_collision == defaults.SOLVER_COLLISION_WEIGHT
    help_text = subprocess.run([str(root / "build" / "bin" / "pb4u_sim"), "--help"], capture_output=True, text=True).stdout
    assert "(default 0.5; 0 turns it off)" in help_text


def test_the_machine_reports_its_stolen_cpu_time():
    """pb4u.machine.stolen_share: the share of CPU time between two /proc/stat readings that the
    hypervisor gave away, which the benchmark documents print beside their timings."""
    from pb4u.machine import cpu_ticks, stolen_share
    assert stolen_share((10, 1000), (40, 1300)) == 0.1
    assert stolen_share(None, (40, 1300)) is None and stolen_share((10, 1000), (10, 1000)) is None
    ticks = cpu_ticks()
    if ticks is not None:   # Linux
        assert 0 <= ticks[0] <= ticks[1]
