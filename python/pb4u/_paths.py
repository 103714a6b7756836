"""Where the shipped assets (sample meshes, default weights) live, in a checkout or an install."""
from __future__ import annotations

import sys
from pathlib import Path


def repo_root() -> Path | None:
    """Returns the source checkout this package runs from, or None when it is installed."""
    root = Path(__file__).resolve().parents[2]
    return root if (root / "CMakeLists.txt").exists() and (root / "assets").is_dir() else None


def assets_dir() -> Path:
    """Returns the folder of the shipped assets: ``pb4u/data`` of an installed wheel, ``assets/`` of
    a source checkout, or ``share/pb4u`` of a CMake install into this Python's prefix."""
    candidates = [Path(__file__).resolve().parent / "data"]
    root = repo_root()
    if root is not None:
        candidates.append(root / "assets")
    candidates.append(Path(sys.prefix) / "share" / "pb4u")
    for folder in candidates:
        if folder.is_dir():
            return folder
    raise FileNotFoundError("pb4u's assets were not found in " + ", ".join(map(str, candidates)) + ".")


def asset_path(name: str) -> Path:
    """Returns the path of one shipped asset, raising FileNotFoundError with its name if absent."""
    path = assets_dir() / name
    if not path.exists():
        raise FileNotFoundError(f"The shipped asset '{name}' is missing from {path.parent}.")
    return path
