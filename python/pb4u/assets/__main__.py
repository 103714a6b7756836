"""Generate the project's own meshes.

    python -m pb4u.assets body --out body.obj [--triangles 27000]   (.glb: with skeleton and skin)
    python -m pb4u.assets garment --type tshirt --triangles 11000 --out shirt.obj
    python -m pb4u.assets list
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

import pb4u_cpp
from pb4u.assets.garments import garment_types, make_body, make_garment
from pb4u.assets.rig import write_rigged_glb


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m pb4u.assets", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    body = sub.add_parser("body", help="the mannequin body (closed, A-pose, 1.75 m)")
    body.add_argument("--triangles", type=int, default=27000)
    body.add_argument("--out", required=True)
    garment = sub.add_parser("garment", help="a garment fitted on the mannequin")
    garment.add_argument("--type", required=True, choices=garment_types())
    garment.add_argument("--triangles", type=int, required=True, help="target count, met within 5%%")
    garment.add_argument("--out", required=True)
    sub.add_parser("list", help="list the garment types")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "list":
        print("\n".join(garment_types()))
        return 0
    try:
        if args.command == "body":
            vertices, faces, stats = make_body(args.triangles)
        else:
            vertices, faces, stats = make_garment(args.type, args.triangles)
        if args.out.lower().endswith(".glb"):
            if args.command != "body":
                raise ValueError("only the body is written as a rigged .glb; write garments as .obj")
            write_rigged_glb(args.out, vertices, faces)
        else:
            pb4u_cpp.save_obj(args.out, np.ascontiguousarray(vertices, np.float32), faces)
    except (ValueError, pb4u_cpp.Error) as error:
        print(f"pb4u.assets: error: {error}", file=sys.stderr)
        return 1
    print(json.dumps({"out": args.out, **stats}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
