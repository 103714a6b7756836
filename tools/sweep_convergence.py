#!/usr/bin/env python3
"""Where block descent's sweeps fall short: the walking demo at one level is run with pb4u_sim (the
shipped default, one solve a frame, the guard off) to a frame, and that frame is solved again from
the run's own state by block descent with more and more sweeps (with and without Chebyshev
acceleration) and by Newton's method to convergence. Per solve: the 99th percentile and the
largest edge stretch, the incremental potential, and how far the result is from Newton's.

    .venv/bin/python tools/sweep_convergence.py [--level 4] [--frames 43] [--sweeps 20 50 200 1000]
        [--threads 2] [--json docs/sweep_convergence.json] [--md docs/SWEEP_CONVERGENCE.md]

The solves use pb4u_cpp.BlockDescent and pb4u_cpp.Newton on the potential pb4u_sim's solvers
minimise (pb4u.gap.TRAINING: the solvers' collision weight and distance), with the friction
contacts at t and the body at t+1 from the run's own output. Run it with nothing else on the machine (the times are wall times).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))

import pb4u_cpp  # noqa: E402
from pb4u import gap, machine  # noqa: E402
from pb4u.assets.garments import LEVELS, make_garment  # noqa: E402
from pb4u.catalog import write_atomic  # noqa: E402
from pb4u.gates.measure import edge_stretch  # noqa: E402
from pb4u.graph import GarmentGraph  # noqa: E402
from pb4u.simulate import guard_edges  # noqa: E402

DT = 1.0 / 30.0


def run_demo(binary: Path, garment: Path, frames: int, threads: int, out: Path) -> None:
    cmd = [str(binary), "--garment", str(garment), "--body", str(ROOT / "assets" / "body.glb"), "--body-motion",
           "skeleton", "--loop-motion", "--frames", str(frames), "--threads", str(threads), "--quiet",
           "--max-stretch", "0", "--drift-stretch", "0", "--max-speed", "0", "--substep-motion", "0",
           "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"sweep_convergence: pb4u_sim failed: {p.stderr.strip()}")


def measure(stretch, energy, frame, x, x_star=None) -> dict:
    s = stretch(np.asarray(x, np.float32)[None])[0]
    row = {"p99": float(np.percentile(s, 99)), "max": float(s.max()),
           "potential": gap.energy(energy, frame, x, DT, gap.TRAINING)}
    if x_star is not None:
        row["from_newton_mm"] = float(np.abs(np.asarray(x) - x_star).max() * 1000.0)
    return row


def render(data: dict) -> str:
    m = data["meta"]
    lines = ["# Where the sweeps fall short", "",
             f"Measured {m['date']} on {m['machine']} with `{m['command']}` ({m['threads']} thread{'' if m['threads'] == 1 else 's'}).", "",
             f"The walking demo (`assets/body.glb`'s own walk, looped) with the t-shirt at Lv{m['level']} "
             f"({m['vertices']} vertices), run by `pb4u_sim` with the shipped default (the network + its sweeps, "
             f"one solve a frame, the guard off) to frame {m['frame'] - 1}; frame {m['frame']} is then solved again "
             "from the run's own state. *p99* and *max*: the 99th percentile and the largest edge stretch of "
             "the result; *potential*: the frame's incremental potential (J); *from Newton*: the largest distance "
             "of a vertex from Newton's converged result; *relative gap*: (E − E*) / (E₀ − E*) with E₀ the "
             "inertial prediction's potential. The potential is measured with the body contacts found at each "
             "result (block descent holds its contacts after its first 8 sweeps, so with many sweeps it can end "
             "a little above an earlier sweep's figure here).", "",
             "| solve | ms | p99 stretch | max stretch | potential (J) | relative gap | from Newton (mm) |",
             "|---|---|---|---|---|---|---|"]
    star = data["newton"]["potential"]
    zero = data["inertial"]["potential"]
    for r in [dict(data["run"], label="the run's own frame (pb4u_sim)", ms=None)] + data["rows"] + \
             [dict(data["newton"], label=f"Newton, converged ({data['newton']['iterations']} iterations)")]:
        ms = "–" if r.get("ms") is None else f"{r['ms']:.0f}"
        g = gap.relative_gap(r["potential"], star, zero)
        dist = "–" if r.get("from_newton_mm") is None else f"{r['from_newton_mm']:.1f}"
        lines.append(f"| {r['label']} | {ms} | {r['p99']:.3f} | {r['max']:.3f} | {r['potential']:.5f} | {g:.4f} | {dist} |")
    s = data["where"]
    lines += ["", f"The 1% most stretched edges of the run's frame lie at the top of the shirt, where it hangs from "
              f"the shoulders: their rest midpoints span y {s['y'][0]:.3f}–{s['y'][1]:.3f} m (the shirt spans "
              f"{s['shirt_y'][0]:.3f}–{s['shirt_y'][1]:.3f} m) and |x| {s['abs_x'][0]:.3f}–{s['abs_x'][1]:.3f} m "
              "(5th–95th percentiles)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--binary", default=str(ROOT / "build" / "bin" / "pb4u_sim"))
    p.add_argument("--level", type=int, default=4)
    p.add_argument("--frames", type=int, default=43, help="the frame solved again (the run goes to it)")
    p.add_argument("--sweeps", type=int, nargs="+", default=[20, 50, 200, 1000])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=str(ROOT / "docs" / "sweep_convergence.json"))
    p.add_argument("--md", default=str(ROOT / "docs" / "SWEEP_CONVERGENCE.md"))
    p.add_argument("--render", action="store_true", help="only write the document again from the JSON")
    args = p.parse_args(argv)
    if args.render:
        write_atomic(Path(args.md), render(json.loads(Path(args.json).read_text())))
        return 0
    os.environ["OMP_NUM_THREADS"] = str(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        v, f, _ = make_garment("tshirt", LEVELS[args.level])
        garment = Path(tmp) / f"tshirt_lv{args.level}.obj"
        pb4u_cpp.save_obj(str(garment), np.ascontiguousarray(v, np.float32), np.ascontiguousarray(f, np.int32))
        out = Path(tmp) / "run.h5"
        run_demo(Path(args.binary), garment, args.frames, args.threads, out)
        with h5py.File(out, "r") as h:
            pos = h["garment/positions"][...]
            body = h["body/positions"][...]
            body_faces = h["body/faces"][...]
    rest = np.asarray(v, np.float32)
    faces = np.asarray(f, np.int32)
    t = args.frames - 1
    frame = gap.Frame(pos[t], pos[t - 1], body[t], body[t + 1], body_faces)
    stretch = edge_stretch(rest, faces)
    energy = pb4u_cpp.Energy(rest, faces)
    started = time.perf_counter()
    x_star, _, report = gap.newton_step(pb4u_cpp.Newton(rest, faces), frame, DT, gap.CONVERGED)
    newton_ms = (time.perf_counter() - started) * 1000.0
    newton = dict(measure(stretch, energy, frame, x_star), ms=newton_ms, iterations=int(report["iterations"]),
                  converged=bool(report["converged"]))
    vbd = pb4u_cpp.BlockDescent(rest, faces)
    rows = []
    # Chebyshev and plain sweeps as pb4u_sim runs them (a rigid shift before each), then Chebyshev
    # sweeps without the shift
    for rho, shift, name in ((0.999, True, "Chebyshev"), (0.0, True, "plain"), (0.999, False, "Chebyshev, no rigid shift")):
        for sweeps in args.sweeps:
            started = time.perf_counter()
            x, _ = vbd.step(frame.x_t, frame.v_t, dt=DT, friction=gap.FRICTION, body_next=frame.query_next,
                            contact_t=frame.contact_t, iterations=sweeps, contact_radius=gap.RADIUS, chebyshev_rho=rho,
                            rigid_shift=shift, **gap.TRAINING)
            ms = (time.perf_counter() - started) * 1000.0
            rows.append(dict(measure(stretch, energy, frame, x, x_star), label=f"block descent, {sweeps} sweeps ({name})",
                             ms=ms, sweeps=sweeps, chebyshev=rho, rigid_shift=shift))
            print(f"{rows[-1]['label']:40s} {ms:8.0f} ms  p99 {rows[-1]['p99']:.3f}  max {rows[-1]['max']:.3f}", flush=True)
    run_row = measure(stretch, energy, frame, pos[t + 1], x_star)
    edges = guard_edges(GarmentGraph.build(rest, faces))[0].numpy()   # the edges `stretch` measures, in its order
    s = stretch(pos[t + 1][None])[0]
    top = rest[edges[s > np.percentile(s, 99)]].mean(1)
    where = {"y": np.percentile(top[:, 1], [5, 95]).tolist(), "abs_x": np.percentile(np.abs(top[:, 0]), [5, 95]).tolist(),
             "shirt_y": [float(rest[:, 1].min()), float(rest[:, 1].max())]}
    meta = {"date": datetime.date.today().isoformat(), "machine": machine.describe(),
            "threads": args.threads, "level": args.level, "frame": args.frames, "vertices": len(rest),
            "command": "tools/sweep_convergence.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    data = {"meta": meta, "run": run_row, "inertial": measure(stretch, energy, frame, frame.x_t + frame.v_t),
            "newton": newton, "rows": rows, "where": where}
    write_atomic(Path(args.json), json.dumps(data, indent=1))
    write_atomic(Path(args.md), render(data))
    print(f"wrote {args.md} and {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
