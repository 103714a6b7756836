#!/usr/bin/env python3
"""Vertex block descent (pb4u_cpp.BlockDescent): time per sweep and distance to each frame's optimum.

    .venv/bin/python tools/bench_vbd.py --levels 1,2,3,4 --threads 1,2 --json docs/block_descent.json

For each level (the t-shirt at Lv1–Lv4 on the still sample body, 30 fps, gravity, cotton, the
training's collision penalty, no friction) it takes the frame after one converged Newton frame from
rest, solves that frame by Newton's method to convergence (E*), and runs block descent from its
inertial prediction (E0): the relative gap (E − E*)/(E0 − E*) after 1 to 200 sweeps, with and
without Chebyshev acceleration. Times come from the solver's own clock (`record_time`): the median
sweep (the colours' vertex solves), the same without bending (what the hinges cost), and the median
whole iteration with Chebyshev acceleration (sweep, rigid shift, Chebyshev step and, in the first
sweeps, the body query), against which the targets are held; the wall time of a whole step of
`--sweeps` sweeps is given beside them. Writes docs/BLOCK_DESCENT.md and, with --json, one row per
level and thread count.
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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))
from pb4u import defaults  # noqa: E402
from pb4u.catalog import write_atomic  # noqa: E402
TARGET_MS = {1: 1.5, 4: 6.0}      # one iteration on 2 cores (tools/bench_engine.py holds it too)
GAP_SWEEPS = (1, 10, 20, 50, 100, 200)


def machine() -> str:
    from pb4u.machine import describe
    return describe()


def load_average() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "unknown"


def sample_body():
    """The shipped sample body (assets/body.obj) as float32 vertices and int32 faces."""
    import pb4u_cpp
    from pb4u._paths import asset_path
    mesh = pb4u_cpp.load_mesh(str(asset_path("body.obj")))
    return np.ascontiguousarray(mesh.vertices, np.float32), np.ascontiguousarray(mesh.faces, np.int32)


def make_frame(level: int, body, newton_iterations: int):
    """The t-shirt at `level` one converged Newton frame after rest: (rest, faces, x_t, v_t)."""
    import pb4u_cpp
    from pb4u.assets.garments import LEVELS, make_garment
    v, f, _ = make_garment("tshirt", LEVELS[level])
    rest, faces = np.ascontiguousarray(v, np.float32), np.ascontiguousarray(f, np.int32)
    query = pb4u_cpp.BodyQuery(*body)
    from pb4u.simulate import push_out_mesh
    x0, _ = push_out_mesh(query, rest, rest, faces)   # as the runner starts
    x0 = np.ascontiguousarray(x0, np.float32)
    newton = pb4u_cpp.Newton(rest, faces)
    x1, rep = newton.step(x0, np.zeros_like(x0), friction=0.0, body_next=query, max_iterations=newton_iterations)
    return rest, faces, x0, x1, rep


def gaps(history, e0: float, e_opt: float) -> dict[int, float]:
    return {k: (history[k] - e_opt) / (e0 - e_opt) for k in GAP_SWEEPS if k < len(history)}


def time_step(vbd, x_t, v_t, query, sweeps: int, rho: float, repeats: int, rigid_shift: bool = True, **options) -> float:
    times = []
    extra = dict(options) if rigid_shift else dict(options, rigid_shift=False)   # a baseline build may have no rigid shift
    for _ in range(repeats):
        t0 = time.perf_counter()
        vbd.step(x_t, v_t, friction=0.0, body_next=query, iterations=sweeps, chebyshev_rho=rho, **extra)
        times.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(times))


def timed_steps(vbd, x_t, v_t, query, sweeps: int, rho: float, repeats: int, **options) -> dict[str, float]:
    """`repeats` steps of `sweeps` sweeps timed by the solver's own clock (record_time): the median ms
    of one sweep and of one whole iteration (its body query, rigid shift and Chebyshev step too) over
    every iteration of every run, and the median wall ms of a whole step."""
    sweep, iteration, step = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, r = vbd.step(x_t, v_t, friction=0.0, body_next=query, iterations=sweeps, chebyshev_rho=rho,
                        record_time=True, **options)
        step.append(1e3 * (time.perf_counter() - t0))
        sweep += r["sweep_ms"]
        iteration += r["iteration_ms"]
    return {"sweep": float(np.median(sweep)), "iteration": float(np.median(iteration)), "step": float(np.median(step))}


def median_of_rounds(measures: dict, rounds: int) -> dict[str, dict[str, float]]:
    """Each of `measures` (name: a call returning timed_steps' figures) `rounds` times, the measures
    taken in turns, and per measure the median of each figure over the rounds: a shared machine's
    slow spells then fall on every measure alike and on few rounds."""
    got = {name: [] for name in measures}
    for _ in range(rounds):
        for name, measure in measures.items():
            got[name].append(measure())
    return {name: {key: float(np.median([t[key] for t in ts])) for key in ts[0]} for name, ts in got.items()}


def worker(args) -> int:
    """--worker NPZ: times a whole Chebyshev step of --sweeps sweeps of the frame in NPZ with the
    pb4u_cpp this interpreter imports (--threads of it, --repeats runs); prints the median ms."""
    import pb4u_cpp
    z = np.load(args.worker)
    pb4u_cpp.set_num_threads(int(args.threads))
    query = pb4u_cpp.BodyQuery(z["body_vertices"], z["body_faces"])
    vbd = pb4u_cpp.BlockDescent(z["rest"], z["faces"])
    rho = pb4u_cpp.BlockDescent.default_chebyshev_rho
    time_step(vbd, z["x_t"], z["v_t"], query, args.sweeps, rho, 1)
    print(json.dumps({"step_ms": time_step(vbd, z["x_t"], z["v_t"], query, args.sweeps, rho, args.repeats)}))
    return 0


def compare_with_baseline(frame: Path, threads: int, args) -> tuple[float, float]:
    """Median ms of a whole Chebyshev step with the baseline's pb4u_cpp and with this one, each in its
    own process, taken in turns (three rounds) so that both see the same machine."""
    def run(pythonpath: str) -> float:
        # a shared libpb4u.so.0 beside the module comes first too (a copy of the baseline's own)
        env = dict(os.environ, PYTHONPATH=pythonpath + os.pathsep + str(ROOT / "python"),
                   LD_LIBRARY_PATH=os.pathsep.join(p for p in (pythonpath, os.environ.get("LD_LIBRARY_PATH", "")) if p))
        out = subprocess.run([sys.executable, __file__, "--worker", str(frame), "--threads", str(threads),
                              "--sweeps", str(args.sweeps), "--repeats", str(args.repeats)],
                             env=env, check=True, capture_output=True, text=True).stdout
        return json.loads(out.strip().splitlines()[-1])["step_ms"]
    import pb4u_cpp
    ours = str(Path(pb4u_cpp.__file__).resolve().parent)
    base, new = [], []
    for _ in range(3):
        base.append(run(args.baseline))
        new.append(run(ours))
    return float(np.median(base)), float(np.median(new))


def iteration_parts(level: int, threads: list[int], body, args) -> dict[int, float]:
    """--parts: where an iteration's time goes beyond its sweep. The median iteration (the solver's
    clock, every iteration of `repeats` steps, `rounds` rounds taken in turns) with the rigid shift
    and the Chebyshev step each on or off; printed, not written to the document. Returns the
    default's (Chebyshev + shift) median iteration per thread count."""
    import pb4u_cpp
    if level not in FRAMES:
        rest, faces, x0, x1, _ = make_frame(level, body, args.newton_iters)
        FRAMES[level] = (x1, np.ascontiguousarray(x1 - x0, np.float32), pb4u_cpp.BlockDescent(rest, faces))
    x_t, v_t, vbd = FRAMES[level]
    query = pb4u_cpp.BodyQuery(*body)
    rho = pb4u_cpp.BlockDescent.default_chebyshev_rho
    kinds = {"Chebyshev + shift": (rho, {}), "Chebyshev": (rho, {"rigid_shift": False}),
             "plain + shift": (0.0, {}), "plain": (0.0, {"rigid_shift": False})}
    default = {}
    for n in threads:
        pb4u_cpp.set_num_threads(n)
        for r, options in kinds.values():
            time_step(vbd, x_t, v_t, query, args.sweeps, r, 1, **options)   # warm-up
        timed = median_of_rounds({name: (lambda r=r, options=options: timed_steps(
            vbd, x_t, v_t, query, args.sweeps, r, args.repeats, **options)) for name, (r, options) in kinds.items()},
            args.rounds)
        print(f"Lv{level}, {n} thread(s): median ms of a sweep / of an iteration")
        for name, t in timed.items():
            print(f"  {name:18s} {t['sweep']:7.3f} / {t['iteration']:7.3f}")
        default[n] = timed["Chebyshev + shift"]["iteration"]
    return default


FRAMES: dict = {}   # --parts: each level's frame and solver, made once for all samples


def parts_samples(args) -> None:
    """--parts --samples N: N samples of iteration_parts `--spacing` seconds apart (this machine's
    speed drifts over minutes), then the median over the samples of the default's iteration."""
    body = sample_body()
    levels = [int(x) for x in args.levels.split(",") if x]
    threads = [int(x) for x in args.threads.split(",") if x]
    got: dict[tuple[int, int], list[float]] = {}
    for k in range(args.samples):
        if k > 0:
            time.sleep(args.spacing)
        print(f"sample {k + 1} of {args.samples}, {datetime.datetime.now().strftime('%H:%M:%S')}")
        for level in levels:
            for n, ms in iteration_parts(level, threads, body, args).items():
                got.setdefault((level, n), []).append(ms)
    if args.samples > 1:
        print("median iteration (Chebyshev + shift) over the samples:")
        for (level, n), ms in got.items():
            target = TARGET_MS.get(level)
            within = sum(m <= target for m in ms) if target else 0
            print(f"  Lv{level}, {n} thread(s): {float(np.median(ms)):.3f} ms (samples "
                  + ", ".join(f"{m:.2f}" for m in ms) + ")"
                  + (f"; target {target} ms, met by {within} of {len(ms)}" if target else ""))


def bench_level(level: int, threads: list[int], body, args) -> list[dict]:
    import pb4u_cpp
    rho_default = pb4u_cpp.BlockDescent.default_chebyshev_rho
    print(f"bench_vbd: Lv{level}: making the t-shirt and its first frame ...", file=sys.stderr)
    rest, faces, x0, x1, rep1 = make_frame(level, body, args.newton_iters)
    query = pb4u_cpp.BodyQuery(*body)
    x_t, v_t = x1, np.ascontiguousarray(x1 - x0, np.float32)
    newton = pb4u_cpp.Newton(rest, faces)
    t0 = time.perf_counter()
    _, rep = newton.step(x_t, v_t, friction=0.0, body_next=query, max_iterations=args.newton_iters)
    newton_ms = 1e3 * (time.perf_counter() - t0)
    vbd = pb4u_cpp.BlockDescent(rest, faces)
    accuracy = {}
    for name, rho in (("plain", 0.0), ("chebyshev", rho_default)):
        _, r = vbd.step(x_t, v_t, friction=0.0, body_next=query, iterations=max(GAP_SWEEPS), chebyshev_rho=rho,
                        record_energy=True)
        accuracy[name] = gaps(r["energy_history"], r["energy_history"][0], rep["energy"])
    rows = []
    for n in threads:
        pb4u_cpp.set_num_threads(n)
        row = {"level": level, "vertices": len(rest), "triangles": len(faces), "colours": vbd.num_colours,
               "threads": n, "sweeps": args.sweeps, "repeats": args.repeats, "rho": rho_default, "newton_converged": bool(rep["converged"]),
               "newton_iterations": int(rep["iterations"]), "newton_ms": newton_ms, "gap": accuracy}
        # the same sweeps without bending (material bending 0): what the hinges cost
        flat = pb4u_cpp.Material()
        flat.bending = 0.0
        kinds = {"plain": (0.0, {}), "chebyshev": (rho_default, {}), "no_bending": (0.0, {"material": flat})}
        for rho, options in kinds.values():
            time_step(vbd, x_t, v_t, query, args.sweeps, rho, 1, **options)   # warm-up: buffers and thread team
        timed = median_of_rounds({name: (lambda rho=rho, options=options: timed_steps(
            vbd, x_t, v_t, query, args.sweeps, rho, args.repeats, **options)) for name, (rho, options) in kinds.items()},
            args.rounds)
        for name in ("plain", "chebyshev"):
            for key in ("sweep", "iteration", "step"):
                row[f"{name}_{key}_ms"] = timed[name][key]
        row["plain_sweep_ms_no_bending"] = timed["no_bending"]["sweep"]
        row["rounds"] = args.rounds
        # the same whole step without the rigid shift before each sweep: what the shift costs
        row["chebyshev_unshifted_step_ms"] = time_step(vbd, x_t, v_t, query, args.sweeps, rho_default, args.repeats,
                                                       rigid_shift=False)
        if args.baseline:
            with tempfile.TemporaryDirectory() as tmp:
                frame = Path(tmp) / "frame.npz"
                np.savez(frame, rest=rest, faces=faces, x_t=x_t, v_t=v_t, body_vertices=body[0], body_faces=body[1])
                row["baseline_step_ms"], row["compared_step_ms"] = compare_with_baseline(frame, n, args)
                row["baseline"] = args.baseline_label or args.baseline
        rows.append(row)
        print(f"Lv{level} V {row['vertices']:6d} colours {row['colours']:2d} threads {n}: sweep "
              f"{row['plain_sweep_ms']:.2f} ms (no bending {row['plain_sweep_ms_no_bending']:.2f}), iteration "
              f"{row['chebyshev_iteration_ms']:.2f} ms with Chebyshev, step of {args.sweeps} "
              f"{row['chebyshev_step_ms']:.1f} ms; gap after 20/100/200 sweeps "
              + " / ".join(f"{accuracy['chebyshev'].get(k, float('nan')):.1e}" for k in (20, 100, 200))
              + " (plain " + " / ".join(f"{accuracy['plain'].get(k, float('nan')):.1e}" for k in (20, 100, 200))
              + f"); Newton {rep['iterations']} iterations, {newton_ms:.0f} ms", file=sys.stderr)
    return rows


def write_markdown(rows, args, path: Path, command: str, load: tuple[str, str], when: tuple[str, str],
                   stolen: float | None = None) -> None:
    lines = [
        "# Vertex block descent: time per sweep and distance to the optimum", "",
        f"Measured {when[0]} on {when[1]}, with `{command}`; load average "
        f"{load[0]} before and {load[1]} after (the machine was shared: timings are upper bounds)"
        + (f"; the hypervisor took {100 * stolen:.1f}% of the CPU time during the run." if stolen is not None else ".")
        + "", "",
        "The t-shirt at each level on the still sample body, 30 fps, gravity, cotton, the training's collision "
        f"penalty ({defaults.text(defaults.SOLVER_COLLISION_WEIGHT)}, ε = 2 mm), no friction; the frame after one converged Newton frame from rest. "
        + (f"*Sweep*: the median over {rows[0]['rounds']} rounds (plain, Chebyshev and no bending taken in turns) "
           f"of the median over the {args.sweeps} sweeps of {args.repeats} steps of one sweep (the colours' "
           "vertex solves), timed by the solver's own clock (`record_time`); *no bending*: the same with the "
           "material's bending at 0, so the difference is what the hinges cost; *iteration*: the median of a whole "
           f"iteration with Chebyshev acceleration, its sweep, the rigid shift before it, its Chebyshev step and, in "
           f"the first 8, the body query; *step*: the wall time of a whole step of {args.sweeps} iterations (with the "
           "conversions and the first body query); *no shift*: the same step without the rigid shift.")
        + f" Chebyshev: ρ = {rows[0]['rho']}, each extrapolation checked against a full evaluation of the potential.", "",
        "| level | vertices | colours | threads | sweep ms | sweep ms, no bending | sweep ms, Chebyshev | iteration ms, Chebyshev | step ms, Chebyshev | step ms, no shift | step ms / sweeps | target ms/iteration (2 cores) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        target = TARGET_MS.get(r["level"])
        lines.append(f"| Lv{r['level']} | {r['vertices']} | {r['colours']} | {r['threads']} | {r['plain_sweep_ms']:.2f} | "
                     f"{r['plain_sweep_ms_no_bending']:.2f} | {r['chebyshev_sweep_ms']:.2f} | "
                     f"{r['chebyshev_iteration_ms']:.2f} | {r['chebyshev_step_ms']:.1f} | "
                     f"{r['chebyshev_unshifted_step_ms']:.1f} | "
                     f"{r['chebyshev_step_ms'] / r['sweeps']:.2f} | " + (f"{target:.1f}" if target else "–") + " |")
    if any("baseline_step_ms" in r for r in rows):
        base = next(r for r in rows if "baseline_step_ms" in r)
        lines += ["", f"Against the baseline build `{base.get('baseline', '?')}`: a whole Chebyshev step of "
                  f"{args.sweeps} sweeps with its pb4u_cpp and with this one, each in its own process, taken in "
                  f"turns (median of three rounds of {args.repeats} runs' medians):", "",
                  "| level | threads | baseline step ms | this step ms | speed-up |", "|---|---|---|---|---|"]
        for r in rows:
            if "baseline_step_ms" in r:
                lines.append(f"| Lv{r['level']} | {r['threads']} | {r['baseline_step_ms']:.1f} | "
                             f"{r['compared_step_ms']:.1f} | {r['baseline_step_ms'] / r['compared_step_ms']:.2f}× |")
    lines += ["", "The targets below are held against *iteration ms, Chebyshev*: one iteration of the default "
              "solver, timed by its own clock; *step ms / sweeps* (a whole step, with its conversions and its "
              "first body query, divided by its sweeps) is given beside it."]
    lines += ["", "Relative gap (E − E*)/(E0 − E*) after so many sweeps, E* from Newton's method (converged), E0 at "
              "the inertial prediction; plain sweeps / with Chebyshev acceleration:", "",
              "| level | Newton iterations, ms | " + " | ".join(f"{k} sweeps" for k in GAP_SWEEPS) + " |",
              "|---|---|" + "---|" * len(GAP_SWEEPS)]
    seen = set()
    for r in rows:
        if r["level"] in seen:
            continue
        seen.add(r["level"])
        g = r["gap"]
        cells = [f"{g['plain'].get(k, float('nan')):.1e} / {g['chebyshev'].get(k, float('nan')):.1e}" for k in GAP_SWEEPS]
        conv = "" if r["newton_converged"] else " (not converged)"
        lines.append(f"| Lv{r['level']} | {r['newton_iterations']}{conv}, {r['newton_ms']:.0f} | " + " | ".join(cells) + " |")
    lines += ["", "Against the targets (one iteration on 2 cores):", ""] + [f"- {t}" for t in targets(rows)] + [""]
    for note in getattr(args, "note", None) or []:
        lines += [note, ""]
    if max(float(load[0].split()[0]), float(load[1].split()[0])) > (os.cpu_count() or 1):
        lines += ["The load average was above the number of cores: other processes held them, so threads waited "
                  "for each other at every colour's barrier, and the times with more than one thread measure that "
                  "wait more than the solver.", ""]
    write_atomic(path, "\n".join(lines))


def targets(rows) -> list[str]:
    out = []
    for level, limit in sorted(TARGET_MS.items()):
        for r in rows:
            if r["level"] != level:
                continue
            per_sweep = r["chebyshev_step_ms"] / r["sweeps"]
            measured = r["chebyshev_iteration_ms"]
            verdict = "met" if measured <= limit and r["threads"] >= 2 else "MISSED" if r["threads"] >= 2 else "for reference"
            out.append(f"{verdict}: Lv{level}, {r['threads']} thread{'s' if r['threads'] > 1 else ''}: "
                       f"{measured:.2f} ms an iteration ({per_sweep:.2f} ms per sweep of a whole step) "
                       f"(target {limit:.1f} ms on 2 cores)")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--levels", default="1,2,3,4", help="comma-separated resolution levels (1-4)")
    p.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    p.add_argument("--sweeps", type=int, default=20, help="sweeps of the shorter timed step")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per measurement (median)")
    p.add_argument("--rounds", type=int, default=3, help="rounds of every timed measurement, taken in turns (median)")
    p.add_argument("--newton-iters", type=int, default=200, help="cap on Newton's iterations for E*")
    p.add_argument("--json", help="write one row per level and thread count")
    p.add_argument("--out", default=str(ROOT / "docs" / "BLOCK_DESCENT.md"))
    p.add_argument("--render", metavar="JSON", help="only write the document again from a --json file")
    p.add_argument("--baseline", metavar="DIR",
                   help="a folder holding another build's pb4u_cpp module (e.g. build/python of an earlier commit): "
                        "its whole step is timed beside this one's, in turns, and the speed-up reported; a build with a "
                        "shared libpb4u needs a copy of its libpb4u.so.0 in the folder too")
    p.add_argument("--baseline-label", help="how the document names the baseline (default: its folder)")
    p.add_argument("--note", action="append", default=[], help="a paragraph to add at the end of the document")
    p.add_argument("--parts", action="store_true",
                   help="only print the median iteration with the rigid shift and the Chebyshev step each on or off")
    p.add_argument("--samples", type=int, default=1, help="--parts: samples, --spacing seconds apart")
    p.add_argument("--spacing", type=float, default=30.0, help="--parts: seconds between samples")
    p.add_argument("--worker", metavar="NPZ", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        return worker(args)
    if args.parts:
        parts_samples(args)
        return 0
    if args.render:
        data = json.loads(Path(args.render).read_text())
        meta, rows = data["meta"], data["rows"]
        for r in rows:   # JSON keys are strings: the sweep counts back to numbers
            r["gap"] = {name: {int(k): v for k, v in g.items()} for name, g in r["gap"].items()}
        args.sweeps, args.repeats = rows[0]["sweeps"], rows[0].get("repeats", 5)
        args.note = args.note or meta.get("notes", [])
        write_markdown(rows, args, Path(args.out), meta["command"], tuple(meta["load_average"]),
                       (meta["date"], meta["machine"]), meta.get("stolen"))
        print(f"wrote {args.out}")
        return 0
    body = sample_body()
    levels = [int(x) for x in args.levels.split(",") if x]
    threads = [int(x) for x in args.threads.split(",") if x]
    command = "tools/bench_vbd.py " + " ".join(argv if argv is not None else sys.argv[1:])
    from pb4u.machine import cpu_ticks, stolen_share
    load_before, ticks_before = load_average(), cpu_ticks()
    rows = [row for level in levels for row in bench_level(level, threads, body, args)]
    load = (load_before, load_average())
    stolen = stolen_share(ticks_before, cpu_ticks())
    when = (datetime.date.today().isoformat(), machine())
    write_markdown(rows, args, Path(args.out), command, load, when, stolen)
    for line in targets(rows):
        print(line)
    if args.json:
        meta = {"date": when[0], "machine": when[1], "command": command, "load_average": list(load), "stolen": stolen,
                "notes": args.note}
        write_atomic(Path(args.json), json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    print(f"wrote {args.out}" + (f" and {args.json}" if args.json else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
