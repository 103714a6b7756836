"""Shared fixtures: where the build, the sample assets and the third-party meshes are."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BUILD = Path(os.environ.get("PB4U_BUILD_DIR", ROOT / "build"))
SHARED_DATA = ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


def load_tool(name: str):
    """A script of tools/ imported as a module (tools/NAME.py)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def sim_binary() -> Path:
    path = BUILD / "bin" / "pb4u_sim"
    if not path.exists():
        pytest.fail(f"{path} is missing: build the project first (tools/setup.sh).")
    return path


@pytest.fixture(scope="session")
def tshirt_levels() -> dict:
    """The t-shirt at the four resolution levels, {level: (vertices, faces, stats)}, generated once
    for the session (the asset and parity tests both use them; they take about 40 s to make)."""
    from pb4u.assets.garments import LEVELS, make_garment
    return {level: make_garment("tshirt", n) for level, n in LEVELS.items()}


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"third-party meshes not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def body():
    """The shipped body (assets/body.obj): float32 vertices and int32 faces."""
    import numpy as np
    import pb4u_cpp
    mesh = pb4u_cpp.load_mesh(str(ROOT / "assets" / "body.obj"))
    return np.ascontiguousarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32)


@pytest.fixture(scope="session")
def small_garment(tmp_path_factory):
    """A coarse version of the sample shirt (a quick simulation) as OBJ, for the CLI tests."""
    import numpy as np
    import pb4u_cpp
    from pb4u._paths import asset_path
    from pb4u.assets.resample import resample
    mesh = pb4u_cpp.load_mesh(str(asset_path("shirt.obj")))
    v, f, _ = resample(mesh.vertices, mesh.faces, 1500)
    path = tmp_path_factory.mktemp("garment") / "shirt_small.obj"
    pb4u_cpp.save_obj(str(path), np.asarray(v, np.float32), np.asarray(f, np.int32))
    return path
