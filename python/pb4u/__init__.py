"""pb4u: resolution-adaptive garment simulation with a propagation-before-update graph network.

The C++ engine is the extension module ``pb4u_cpp``; this package holds the PyTorch reference,
training, export and the project's asset generators.
"""
from importlib import metadata as _metadata
from pathlib import Path as _Path

from pb4u._paths import asset_path, assets_dir, repo_root

try:
    __version__ = _metadata.version("pb4u")
except _metadata.PackageNotFoundError:  # running from a source checkout
    import re as _re

    _cmake = _Path(__file__).resolve().parents[2] / "CMakeLists.txt"
    _match = _re.search(r"project\(pb4u VERSION ([0-9.]+)", _cmake.read_text()) if _cmake.exists() else None
    __version__ = _match.group(1) if _match else "0+unknown"

__all__ = ["__version__", "asset_path", "assets_dir", "repo_root"]
