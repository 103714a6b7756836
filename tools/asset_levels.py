#!/usr/bin/env python3
"""Measures the project's garments and the MakeHuman garments at the paper's levels Lv1–Lv4:
triangle count against the target, area against the source, minimum angle, share of triangles
under 20°, boundary loops. Prints a table and writes docs/ASSET_LEVELS.md.

    .venv/bin/python tools/asset_levels.py [--makehuman ../shared/data/makehuman] [--out docs/ASSET_LEVELS.md]
"""
from __future__ import annotations

import argparse
import platform
import time
from datetime import date
from pathlib import Path

import pb4u_cpp
from pb4u.assets.garments import LEVELS, garment_types, make_garment
from pb4u.assets.meshing import quality
from pb4u.assets.resample import resample

MAKEHUMAN = ("female_tshirt", "female_leggings", "female_shorts", "female_skirt", "female_croptop",
             "female_jacket_longsleeve", "male_tshirt", "male_longsleeve_shirt", "male_jacket_open_front", "male_pants")


def row(name, level, target, v, f, reference_area, source_loops, seconds):
    q = quality(v, f)
    loops = len(pb4u_cpp.build_topology(len(v), f).boundary_loops)
    return {"garment": name, "level": level, "target": target, "triangles": q["triangles"],
            "count_error": q["triangles"] / target - 1.0, "area": q["area"], "area_error": q["area"] / reference_area - 1.0,
            "min_angle": q["min_angle"], "share_under_20": q["share_under_20"], "loops": loops,
            "source_loops": source_loops, "seconds": seconds}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    root = Path(__file__).resolve().parents[1]
    p.add_argument("--makehuman", default=str(root.parent / "shared" / "data" / "makehuman"))
    p.add_argument("--out", default=str(root / "docs" / "ASSET_LEVELS.md"))
    args = p.parse_args()
    rows = []
    for kind in garment_types():
        meshes = {}
        for level, target in LEVELS.items():
            t = time.time()
            v, f, _ = make_garment(kind, target)
            meshes[level] = (v, f, time.time() - t)
        reference = quality(*meshes[4][:2])["area"]  # the finest level
        for level, (v, f, s) in meshes.items():
            rows.append(row(kind, level, LEVELS[level], v, f, reference, "–", s))
            print(rows[-1], flush=True)
    mh = Path(args.makehuman)
    if mh.is_dir():
        for name in MAKEHUMAN:
            source = pb4u_cpp.load_mesh(mh / f"{name}.obj")
            area = quality(source.vertices.astype(float), source.faces)["area"]
            loops = len(pb4u_cpp.build_topology(source).boundary_loops)
            for level, target in LEVELS.items():
                t = time.time()
                v, f, _ = resample(source.vertices, source.faces, target)
                rows.append(row("makehuman/" + name, level, target, v, f, area, loops, time.time() - t))
                print(rows[-1], flush=True)
    lines = ["# Garments at the paper's levels", "",
             f"Measured {date.today().isoformat()} on {platform.machine()} with `.venv/bin/python tools/asset_levels.py`.",
             "Project garments are cut from their shells at each level (area error against Lv4); MakeHuman garments "
             "are resampled from the shipped coarse mesh (area error against it).", "",
             "| garment | level | triangles (target) | count error | area error | min angle | under 20° | loops | seconds |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        loops = f"{r['loops']}" + (f" / {r['source_loops']}" if r["source_loops"] != "–" else "")
        lines.append(f"| {r['garment']} | Lv{r['level']} | {r['triangles']} ({r['target']}) | {100 * r['count_error']:+.1f}% | "
                     f"{100 * r['area_error']:+.2f}% | {r['min_angle']:.1f}° | {100 * r['share_under_20']:.3f}% | {loops} | "
                     f"{r['seconds']:.1f} |")
    worst = max(abs(r["count_error"]) for r in rows)
    lines += ["", f"Largest count error: {100 * worst:.1f}% (target: 5%)."]
    Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
