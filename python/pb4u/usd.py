"""A run's .h5 as USD, for pipelines that hand caches between Houdini, Maya, Omniverse and Blender.

    python -m pb4u.usd RUN.h5 --out RUN.usdc

The stage holds /Run/Garment and, with a body, /Run/Body: meshes with their triangles and their
points time-sampled at every frame (time code = frame, the start at 0), in metres (metersPerUnit
1), y up, at the run's frame rate (timeCodesPerSecond = framesPerSecond = the run's fps). Written
through usd-core (OpenUSD from PyPI) whole or not at all: .usdc (binary) or .usda (text), by the
name's extension.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import h5py
import numpy as np


def _mesh(stage, path: str, frames: np.ndarray, faces: np.ndarray):
    from pxr import UsdGeom, Vt

    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * int(faces.shape[0])))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces.reshape(-1), np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    points, extent = mesh.CreatePointsAttr(), mesh.CreateExtentAttr()
    for t, positions in enumerate(frames):
        p = np.ascontiguousarray(positions, np.float32)
        points.Set(Vt.Vec3fArray.FromNumpy(p), float(t))
        extent.Set(Vt.Vec3fArray.FromNumpy(np.stack([p.min(axis=0), p.max(axis=0)])), float(t))
    return mesh


def h5_to_usd(h5_path: str | Path, out: str | Path) -> Path:
    """Writes the run in `h5_path` (a pb4u_sim or pb4u.batch .h5) to `out` (.usdc or .usda) and
    returns its path. Raises ValueError for a file that is not a run."""
    from pxr import Sdf, Usd, UsdGeom

    h5_path, out = Path(h5_path), Path(out)
    if out.suffix not in (".usdc", ".usda", ".usd"):
        raise ValueError(f"the USD output must end in .usdc, .usda or .usd, not '{out.name}'")
    with h5py.File(h5_path, "r") as h5:
        if "garment/positions" not in h5:
            raise ValueError(f"'{h5_path}' holds no run (no garment/positions)")
        garment = h5["garment/positions"][()]
        garment_faces = h5["garment/faces"][()]
        body = h5["body/positions"][()] if "body/positions" in h5 else None
        body_faces = h5["body/faces"][()] if "body/faces" in h5 else None
        fps = float(h5.attrs.get("fps", 30.0))
    tmp = out.with_name(f"{out.stem}.partial-{os.getpid()}{out.suffix}")
    try:
        layer = Sdf.Layer.CreateNew(str(tmp))
        stage = Usd.Stage.Open(layer)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        stage.SetStartTimeCode(0.0)
        stage.SetEndTimeCode(float(garment.shape[0] - 1))
        root = UsdGeom.Xform.Define(stage, "/Run")
        stage.SetDefaultPrim(root.GetPrim())
        _mesh(stage, "/Run/Garment", garment, garment_faces)
        if body is not None and body_faces is not None:
            _mesh(stage, "/Run/Body", body, body_faces)
        layer.Save()
        del stage, layer
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pb4u.usd", description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="the run's .h5 (pb4u_sim --out RUN.h5, or pb4u.batch)")
    parser.add_argument("--out", help="the USD file (.usdc, .usda; default: RUN.usdc beside the .h5)")
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path(args.run).with_suffix(".usdc")
    try:
        h5_to_usd(args.run, out)
    except (OSError, ValueError) as e:
        print(f"pb4u.usd: error: {e}", file=sys.stderr)
        return 1
    print(f"pb4u.usd: wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
