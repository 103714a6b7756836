"""Generate the project's own meshes, resample any garment, rig any A-pose body.

    python -m pb4u.assets body --out body.obj [--triangles 27000]     (.glb: with skeleton and skin)
    python -m pb4u.assets garment --type tshirt --triangles 11000 --out shirt.obj
    python -m pb4u.assets resample --mesh my_shirt.obj --triangles 38000 --out my_shirt_lv4.obj
    python -m pb4u.assets levels (--type tshirt | --mesh my_shirt.obj) --out-dir levels/
    python -m pb4u.assets rig --body my_body.obj --out my_body.glb
    python -m pb4u.assets samples --out-dir assets      (the shipped body.obj, body.glb with a walk, shirt.obj)
    python -m pb4u.assets list

Each command prints one JSON line per mesh written: triangles, vertices, area, min_angle (degrees)
and share_under_20 (share of triangles with an angle under 20°).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

import pb4u_cpp
from pb4u.assets.garments import LEVELS, garment_types, make_garment
from pb4u.assets.mannequin import make_body
from pb4u.assets.resample import resample
from pb4u.assets.rig import rig_body, write_rigged_glb


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m pb4u.assets", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    body = sub.add_parser("body", help="the mannequin body (closed, A-pose, 1.73 m)")
    body.add_argument("--triangles", type=int, default=27000)
    body.add_argument("--out", required=True)
    garment = sub.add_parser("garment", help="a garment fitted on the mannequin")
    garment.add_argument("--type", required=True, choices=garment_types())
    garment.add_argument("--triangles", type=int, required=True, help="target count, met within 5%%")
    garment.add_argument("--out", required=True)
    res = sub.add_parser("resample", help="any garment mesh at another resolution")
    res.add_argument("--mesh", required=True)
    res.add_argument("--triangles", type=int, required=True)
    res.add_argument("--out", required=True)
    levels = sub.add_parser("levels", help="a garment at the paper's levels Lv1–Lv4 (11K, 18K, 25K, 38K)")
    source = levels.add_mutually_exclusive_group(required=True)
    source.add_argument("--type", choices=garment_types())
    source.add_argument("--mesh")
    levels.add_argument("--out-dir", required=True)
    rig = sub.add_parser("rig", help="fit the mannequin's skeleton to an A-pose body; write a skinned GLB")
    rig.add_argument("--body", required=True)
    rig.add_argument("--out", required=True)
    samples = sub.add_parser("samples", help="the shipped sample files: body.obj, body.glb (2 s walk), shirt.obj")
    samples.add_argument("--out-dir", required=True)
    sub.add_parser("list", help="list the garment types")
    return parser


def write_samples(out_dir: Path) -> None:
    """The demo's files: the mannequin (OBJ, and GLB with skeleton, skin and a 2 s walk) and an
    11K-triangle T-shirt."""
    out_dir.mkdir(parents=True, exist_ok=True)
    vertices, faces, stats = make_body()
    _save(str(out_dir / "body.obj"), vertices, faces, stats)
    rigged = out_dir / "body.glb"
    write_rigged_glb(rigged, vertices, faces)
    body = pb4u_cpp.load_skinned_body(rigged)
    walk = pb4u_cpp.procedural_motion(body, {"kind": "walk", "duration": 2.0, "period": 1.0, "amplitude": 1.0,
                                             "ramp": 0.3})
    tracks = {name: walk.track(j) for j, name in enumerate(body.joint_names)
              if len(walk.track(j)["rotation_times"]) or len(walk.track(j)["translation_times"])}
    write_rigged_glb(rigged, vertices, faces, animations=[("walk", tracks)])
    print(json.dumps({"out": str(rigged), "animation": "walk", "duration": walk.duration}))
    _save(str(out_dir / "shirt.obj"), *make_garment("tshirt", 11000))


def _save(path: str, vertices, faces, stats: dict) -> None:
    pb4u_cpp.save_obj(path, np.ascontiguousarray(vertices, np.float32), faces)
    print(json.dumps({"out": str(path), **stats}))


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "list":
            print("\n".join(garment_types()))
        elif args.command == "body":
            vertices, faces, stats = make_body(args.triangles)
            if args.out.lower().endswith(".glb"):
                write_rigged_glb(args.out, vertices, faces)
                print(json.dumps({"out": args.out, **stats}))
            else:
                _save(args.out, vertices, faces, stats)
        elif args.command == "garment":
            _save(args.out, *make_garment(args.type, args.triangles))
        elif args.command == "resample":
            source = pb4u_cpp.load_mesh(args.mesh)
            _save(args.out, *resample(source.vertices, source.faces, args.triangles))
        elif args.command == "levels":
            out = Path(args.out_dir)
            out.mkdir(parents=True, exist_ok=True)
            source = pb4u_cpp.load_mesh(args.mesh) if args.mesh else None
            stem = args.type or Path(args.mesh).stem
            for level, triangles in LEVELS.items():
                mesh = resample(source.vertices, source.faces, triangles) if source else make_garment(args.type, triangles)
                _save(str(out / f"{stem}_lv{level}.obj"), *mesh)
        elif args.command == "samples":
            write_samples(Path(args.out_dir))
        elif args.command == "rig":
            joints = rig_body(args.body, args.out)
            print(json.dumps({"out": args.out, "joints": {k: list(v[1]) for k, v in joints.items()}}))
    except (ValueError, OSError, pb4u_cpp.Error) as error:
        print(f"pb4u.assets: error: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
