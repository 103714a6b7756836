#!/usr/bin/env python3
"""What a whole rollout costs and how far it strays: the walking demo (the t-shirt at one level on
`assets/body.glb`'s own walk, looped) is run for 200 frames by `pb4u_sim` with each method, and
every frame of every run is compared with a Newton rollout converged at every frame (the
reference). Per method: the median ms per frame, the mean and the largest over frames of the
mean vertex distance from the reference, the distance at the last frame, the largest 99th
percentile edge stretch over the frames, and the most vertices inside the body in any frame.

    .venv/bin/python tools/rollout_pricing.py [--level 1] [--frames 200] [--threads 2]
        [--methods gnn gnn+vbd:5 gnn+vbd:20 vbd:20 vbd:50 newton:2 newton:5]
        [--work runs/rollout_pricing] [--json docs/rollout_pricing.json] [--md docs/ROLLOUT_PRICING.md]

Methods: gnn (the network alone, --refine 0), gnn+vbd:N (the network then N block descent sweeps,
--refine N; N = 20 is the shipped default), vbd:N (block descent alone from the inertial
prediction), newton:K (Newton's method capped at K iterations a frame). The reference is
`--solver newton --newton-iters 200`: each frame solved to Newton's tolerance (the frames that hit
the cap are counted in the document). Every run takes pb4u_sim's own defaults otherwise (the
automatic substeps, the step filter), with the divergence guard off so that every run ends and is
priced whole. Each run's output is kept under --work and reused while its command is the same,
so an interrupted study resumes where it stopped. Run it with nothing else on the machine: the
times are wall times.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))

import pb4u_cpp  # noqa: E402
from pb4u import machine  # noqa: E402
from pb4u.assets.garments import LEVELS, make_garment  # noqa: E402
from pb4u.catalog import write_atomic  # noqa: E402
from pb4u.gates.measure import edge_stretch  # noqa: E402

REFERENCE = "newton:converged"
REFERENCE_CAP = 200
GUARD_OFF = ["--max-stretch", "0", "--drift-stretch", "0", "--max-speed", "0"]
DEFAULT_METHODS = ["gnn", "gnn+vbd:5", "gnn+vbd:20", "gnn+vbd:50", "vbd:20", "vbd:50", "vbd:200",
                   "newton:1", "newton:2", "newton:5"]


def method_args(spec: str) -> list[str]:
    """pb4u_sim flags of a method spec (see the module's docstring)."""
    name, _, n = spec.partition(":")
    try:
        if name == "gnn" and not n:
            return ["--refine", "0"]
        if name == "gnn+vbd":
            return ["--refine", str(int(n))]
        if name == "vbd":
            return ["--solver", "vbd", "--vbd-iters", str(int(n))]
        if name == "newton":
            return ["--solver", "newton", "--newton-iters", str(REFERENCE_CAP if n == "converged" else int(n))]
    except ValueError:
        pass
    raise SystemExit(f"rollout_pricing: unknown method {spec!r}: use gnn, gnn+vbd:N, vbd:N or newton:K")


def label(spec: str) -> str:
    name, _, n = spec.partition(":")
    if name == "gnn":
        return "network alone (--refine 0)"
    if name == "gnn+vbd":
        return f"network + {n} sweeps" + (" (the shipped default)" if n == "20" else "")
    if name == "vbd":
        return f"block descent alone, {n} sweeps"
    if n == "converged":
        return "Newton, converged (the reference)"
    return f"Newton, at most {n} iteration{'' if n == '1' else 's'}"


def run(binary: Path, garment: Path, spec: str, frames: int, threads: int, work: Path) -> dict:
    """One pb4u_sim rollout of the demo with `spec`; reuses the kept output of the same command."""
    tag = spec.replace(":", "_").replace("+", "_")
    out, stats = work / f"{tag}.h5", work / f"{tag}.json"
    cmd = [str(binary), "--garment", str(garment), "--body", str(ROOT / "assets" / "body.glb"), "--body-motion",
           "skeleton", "--loop-motion", "--frames", str(frames), "--threads", str(threads), "--quiet", *GUARD_OFF,
           *method_args(spec), "--out", str(out), "--stats-json", str(stats)]
    shown = " ".join(["pb4u_sim", *cmd[1:]]).replace(str(ROOT) + "/", "")
    stamp = work / f"{tag}.cmd"
    if not (out.exists() and stats.exists() and stamp.exists() and stamp.read_text() == shown):
        for p in (out, stats, stamp):
            p.unlink(missing_ok=True)
        print(f"   {spec}: running", file=sys.stderr, flush=True)
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            return {"spec": spec, "command": shown, "error": p.stderr.strip().splitlines()[-1] if p.stderr.strip() else f"exit {p.returncode}"}
        stamp.write_text(shown)
    with h5py.File(out, "r") as h:
        positions = h["garment/positions"][...]
        penetration = h["penetration"][...] if "penetration" in h else None
    return {"spec": spec, "command": shown, "positions": positions, "penetration": penetration,
            "stats": json.loads(stats.read_text())}


def price(result: dict, reference: np.ndarray, stretch) -> dict:
    """The rollout's figures against the reference rollout (frame 0, the shared start, left out)."""
    x = result["positions"].astype(np.float64)
    n = min(len(x), len(reference))
    dist = np.linalg.norm(x[1:n] - reference[1:n], axis=2).mean(axis=1) * 1000.0   # mm, per frame
    p99 = np.percentile(stretch(result["positions"][1:n]), 99, axis=1)
    s = result["stats"]
    row = {"spec": result["spec"], "label": label(result["spec"]), "command": result["command"],
           "ms_per_frame": float(s["ms_per_frame"]["median"]), "frames": int(n - 1),
           "mean_mm": float(dist.mean()), "max_mm": float(dist.max()), "last_mm": float(dist[-1]),
           "p99_stretch_max": float(p99.max()), "substeps": s.get("frame_substeps")}
    if result["penetration"] is not None:
        row["inside_max"] = float(np.max(result["penetration"]))
    if "newton_iterations" in s:
        row["newton_iterations"] = s["newton_iterations"]
    return row


def render(data: dict) -> str:
    m = data["meta"]
    ref = data["reference"]
    unconverged = (ref.get("newton_iterations") or {}).get("unconverged_frames")
    lines = ["# Whole rollouts against a converged Newton rollout", "",
             f"Measured {m['date']} on {m['machine']} with `{m['command']}` ({m['threads']} "
             f"thread{'' if m['threads'] == 1 else 's'}, nothing else running).", "",
             f"The walking demo (`assets/body.glb`'s own walk, looped) with the t-shirt at Lv{m['level']} "
             f"({m['vertices']} vertices), {m['frames']} frames, each method run by `pb4u_sim` with its defaults "
             "(automatic substeps, the step filter) and the divergence guard off. The reference is the Newton "
             f"rollout solved to Newton's tolerance at every frame (`--newton-iters {REFERENCE_CAP}`; "
             f"{'every frame converged' if unconverged == 0 else f'{unconverged} frames hit the cap'}; "
             f"{ref['ms_per_frame']:.0f} ms a frame). *Distance*: the mean over vertices of each frame's distance "
             "from the reference's same frame (mm), averaged over the frames (*mean*), at its worst frame (*max*) "
             "and at the last frame (*last*); *p99 stretch*: the largest over the frames of the 99th percentile "
             "edge length over rest length (the reference's: "
             f"{ref['p99_stretch_max']:.3f}); *inside*: the largest share of vertices inside the body in a frame; "
             "*× reference*: the reference's ms per frame over the method's.", "",
             "| method | ms / frame | × reference | distance mean / max / last (mm) | p99 stretch | inside |",
             "|---|---|---|---|---|---|"]
    for r in sorted(data["rows"], key=lambda r: r.get("ms_per_frame", float("inf"))):
        if "error" in r:
            lines.append(f"| {label(r['spec'])} | failed: {r['error']} | – | – | – | – |")
            continue
        inside = f"{100.0 * r['inside_max']:.2f}%" if "inside_max" in r else "–"
        lines.append(f"| {r['label']} | {r['ms_per_frame']:.0f} | {ref['ms_per_frame'] / r['ms_per_frame']:.1f} | "
                     f"{r['mean_mm']:.1f} / {r['max_mm']:.1f} / {r['last_mm']:.1f} | {r['p99_stretch_max']:.3f} | {inside} |")
    lines += ["", "Commands (each run's output is kept under the work folder and reused while its command is the same):", ""]
    lines += [f"    {r['command']}" for r in [ref] + data["rows"]]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--binary", default=str(ROOT / "build" / "bin" / "pb4u_sim"))
    p.add_argument("--level", type=int, default=1, choices=sorted(LEVELS))
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--methods", nargs="+", default=DEFAULT_METHODS)
    p.add_argument("--work", default=str(ROOT / "runs" / "rollout_pricing"))
    p.add_argument("--json", default=str(ROOT / "docs" / "rollout_pricing.json"))
    p.add_argument("--md", default=str(ROOT / "docs" / "ROLLOUT_PRICING.md"))
    p.add_argument("--render", action="store_true", help="only write the document again from the JSON")
    args = p.parse_args(argv)
    if args.render:
        write_atomic(Path(args.md), render(json.loads(Path(args.json).read_text())))
        return 0
    if args.frames < 2:
        raise SystemExit("rollout_pricing: --frames must be at least 2")
    for spec in args.methods:
        method_args(spec)   # every spec checked before the first run
    os.environ["OMP_NUM_THREADS"] = str(args.threads)
    work = Path(args.work) / f"lv{args.level}_{args.frames}"
    work.mkdir(parents=True, exist_ok=True)
    v, f, _ = make_garment("tshirt", LEVELS[args.level])
    garment = work / f"tshirt_lv{args.level}.obj"
    if not garment.exists():
        pb4u_cpp.save_obj(str(garment), np.ascontiguousarray(v, np.float32), np.ascontiguousarray(f, np.int32))
    stretch = edge_stretch(np.asarray(v, np.float32), np.asarray(f, np.int32))
    binary = Path(args.binary)
    print(f"rollout_pricing: Lv{args.level}, {args.frames} frames; the reference first", file=sys.stderr, flush=True)
    reference = run(binary, garment, REFERENCE, args.frames, args.threads, work)
    if "error" in reference:
        raise SystemExit(f"rollout_pricing: the reference rollout failed: {reference['error']}")
    ref_positions = reference["positions"].astype(np.float64)
    ref_row = price(reference, ref_positions, stretch)
    rows = []
    for spec in args.methods:
        r = run(binary, garment, spec, args.frames, args.threads, work)
        rows.append(r if "error" in r else price(r, ref_positions, stretch))
        if "error" not in r:
            print(f"   {spec}: {rows[-1]['ms_per_frame']:.0f} ms/frame, mean {rows[-1]['mean_mm']:.1f} mm, "
                  f"p99 {rows[-1]['p99_stretch_max']:.3f}", file=sys.stderr, flush=True)
    shown = "tools/rollout_pricing.py " + " ".join(argv if argv is not None else sys.argv[1:])
    data = {"meta": {"date": datetime.date.today().isoformat(), "machine": machine.describe(), "command": shown.strip(),
                     "threads": args.threads, "level": args.level, "vertices": int(len(v)), "frames": args.frames},
            "reference": ref_row, "rows": rows}
    write_atomic(Path(args.json), json.dumps(data, indent=1) + "\n")
    write_atomic(Path(args.md), render(data))
    print(render(data))
    return 0


if __name__ == "__main__":
    sys.exit(main())
