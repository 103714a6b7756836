"""What a few iterations of pb4u_cpp.Newton cost, stage by stage, as a training teacher would call it.

Two garments: the training t-shirt at its training level (make_garment("tshirt", 4000), the Lv0 of
`python -m pb4u.data build --kind train`) and the sample shirt (assets/shirt.obj); each on the still
body (assets/body.obj, its BodyQuery built once) and without a body. The frame start (x_t, v_t)
comes from three converged Newton frames of the garment falling onto the body from rest; the start
point is the shipped network's prediction of the next frame (pb4u_cpp.Simulator with the default
weights), as when a teacher takes "k Newton steps from x_pred". Both bending projections are timed.
Everything runs on one thread, through the Python binding.

    OMP_NUM_THREADS=1 .venv/bin/python tools/bench_newton.py            # writes docs/NEWTON_SPEED.md, docs/newton_speed.json
    OMP_NUM_THREADS=1 .venv/bin/python tools/bench_newton.py --repeats 3 --no-write
    OMP_NUM_THREADS=1 .venv/bin/python tools/bench_newton.py --baseline OLD_BUILD/python --baseline-name "commit X"
    .venv/bin/python tools/bench_newton.py --render                      # the document again from the JSON

Per iteration: a call capped at 3 iterations with a tolerance nothing reaches, its stage times
divided by 3 (the start's contacts and gradient included), median over the repeats; wall time and
the calling thread's CPU time (on a shared machine the first includes waiting for a core). Per call: the
same with 1 iteration, i.e. the whole price of one Newton step from x_pred. Gap closed: the share of
E(x_pred) − E* removed after k iterations, E* the converged optimum of the frame.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))

import pb4u_cpp  # noqa: E402
from pb4u import defaults  # noqa: E402
from pb4u._paths import asset_path  # noqa: E402

STAGES = ("contacts", "gradient", "hessian", "factorize", "solve", "line_search", "conversion")
TRAINING = {"collision_weight": defaults.SOLVER_COLLISION_WEIGHT, "collision_epsilon": defaults.COLLISION_EPSILON,
            "friction": 0.0}   # Newton's defaults, no friction input
PROJECTIONS = ("eigen", "gauss_newton")
GUARD_OFF = {"max_stretch": 0, "max_speed": 0, "drift_frames": 0}


def machine() -> dict:
    from pb4u.machine import cpu_model
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(), "threads": 1,
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "load_average_at_start": os.getloadavg()[0]}


def garments() -> list[tuple[str, np.ndarray, np.ndarray]]:
    from pb4u.assets.garments import make_garment
    v, f, _ = make_garment("tshirt", 4000)
    shirt = pb4u_cpp.load_mesh(str(asset_path("shirt.obj")))
    return [("training t-shirt (Lv0, 4,000 triangles)", np.ascontiguousarray(v, np.float32), np.asarray(f, np.int32)),
            ("sample shirt (assets/shirt.obj)", np.ascontiguousarray(shirt.vertices, np.float32),
             np.asarray(shirt.faces, np.int32))]


def frame_start(solver, rest, faces, body_v, body_f, query):
    """(x_t, v_t, x_prev, x_pred): three converged frames onto the body, then the network's guess."""
    x_t, v_t = rest.copy(), np.zeros_like(rest)
    for _ in range(3):
        x, _ = solver.step(x_t, v_t, body_next=query, max_iterations=100, **TRAINING)
        v_t, x_t = np.ascontiguousarray(x - x_t), x
    x_prev = np.ascontiguousarray(x_t - v_t)
    sim = pb4u_cpp.Simulator(str(asset_path("pb4u_default.h5")), rest, faces, refine=0, **GUARD_OFF)
    x_pred = np.ascontiguousarray(sim.step(x_t, x_prev, friction=0.0, body=query, body_next=body_v), np.float32)
    return x_t, v_t, x_pred


def measure(solver, x_t, v_t, x_pred, query, projection: str, iterations: int, repeats: int) -> dict:
    rows = []
    for _ in range(repeats):
        started, cpu_started = time.perf_counter(), time.thread_time()
        _, report = solver.step(x_t, v_t, start=x_pred, body_next=query, max_iterations=iterations, tolerance=1e-12,
                                bending_projection=projection, **TRAINING)
        wall = 1000.0 * (time.perf_counter() - started)
        cpu = 1000.0 * (time.thread_time() - cpu_started)
        if report["iterations"] != iterations:
            raise RuntimeError(f"expected {iterations} iterations, got {report['iterations']}")
        rows.append({**report["timings_ms"], "wall": wall, "cpu": cpu, "energy": report["energy"],
                     "start_energy": report["start_energy"]})
    med = {key: statistics.median(r[key] for r in rows) for key in rows[0]}
    return med


WORKER = r"""
import json, statistics, sys, time
import numpy as np
import pb4u_cpp
pb4u_cpp.set_num_threads(1)
d = np.load(sys.argv[1])
solver = pb4u_cpp.Newton(d["rest"], d["faces"])
query = pb4u_cpp.BodyQuery(d["body_v"], d["body_f"]) if d["body"] else None
out = {}
for k in (1, 3):
    walls, cpus = [], []
    for _ in range(int(sys.argv[2])):
        t, c = time.perf_counter(), time.thread_time()
        _, r = solver.step(d["x_t"], d["v_t"], body_next=query, max_iterations=k, tolerance=1e-12,
                           collision_weight=pb4u_cpp.defaults.solver_collision_weight,
                           collision_epsilon=pb4u_cpp.defaults.collision_epsilon, friction=0.0)
        walls.append(1000 * (time.perf_counter() - t)); cpus.append(1000 * (time.thread_time() - c))
        assert r["iterations"] == k, r["iterations"]
    out[k] = {"wall": statistics.median(walls), "cpu": statistics.median(cpus)}
print(json.dumps(out))
"""


def default_start_cost(module_dir: str, scene: dict, repeats: int) -> dict:
    """ms of 1 and 3 iterations from the default start (x_t + v_t, eigenvalue projection) with the
    pb4u_cpp found in `module_dir`, in a fresh process: the same call an earlier build can answer."""
    import subprocess
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.npz"
        np.savez(path, **scene)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([module_dir, str(ROOT / "python")]),
               "OMP_NUM_THREADS": "1"}
        done = subprocess.run([sys.executable, "-c", WORKER, str(path), str(repeats)], env=env, check=True,
                              capture_output=True, text=True)
    result = json.loads(done.stdout.strip().splitlines()[-1])
    return {"one_iteration_call_ms": result["1"]["wall"], "ms_per_iteration": result["3"]["wall"] / 3,
            "cpu_ms_per_iteration": result["3"]["cpu"] / 3}


def bench(repeats: int, baseline: str | None = None) -> dict:
    pb4u_cpp.set_num_threads(1)
    body = pb4u_cpp.load_mesh(str(asset_path("body.obj")))
    body_v, body_f = np.ascontiguousarray(body.vertices, np.float32), np.asarray(body.faces, np.int32)
    query = pb4u_cpp.BodyQuery(body_v, body_f)
    results, comparisons = [], []
    for name, rest, faces in garments():
        solver = pb4u_cpp.Newton(rest, faces)
        x_t, v_t, x_pred = frame_start(solver, rest, faces, body_v, body_f, query)
        if baseline and not comparisons:   # the training t-shirt on the body, this build against an earlier one
            scene = {"rest": rest, "faces": faces, "x_t": x_t, "v_t": v_t, "body_v": body_v, "body_f": body_f,
                     "body": True}
            comparisons.append({"garment": name, "body": "still body", "start": "x_t + v_t",
                                "bending_projection": "eigen",
                                "this build": default_start_cost(str(Path(pb4u_cpp.__file__).parent), scene, repeats),
                                "baseline": default_start_cost(baseline, scene, repeats)})
            print("default start, eigen:", json.dumps(comparisons[-1]), flush=True)
        for body_name, q in (("still body", query), ("no body", None)):
            _, star = solver.step(x_t, v_t, start=x_pred, body_next=q, max_iterations=1000,
                                  bending_projection="gauss_newton", **TRAINING)
            for projection in PROJECTIONS:
                one = measure(solver, x_t, v_t, x_pred, q, projection, 1, repeats)
                three = measure(solver, x_t, v_t, x_pred, q, projection, 3, repeats)
                gap = one["start_energy"] - star["energy"]
                row = {"garment": name, "vertices": int(len(rest)), "unknowns": int(3 * len(rest)), "body": body_name,
                       "bending_projection": projection, "ms_one_iteration_call": one["wall"],
                       "ms_per_iteration": three["wall"] / 3, "cpu_ms_per_iteration": three["cpu"] / 3,
                       "cpu_ms_one_iteration_call": one["cpu"],
                       "stages_ms_per_iteration": {s: three[s] / 3 for s in STAGES},
                       "gap_closed_1": (one["start_energy"] - one["energy"]) / gap if gap > 0 else None,
                       "gap_closed_3": (three["start_energy"] - three["energy"]) / gap if gap > 0 else None,
                       "converged_iterations": star["iterations"], "converged": bool(star["converged"]),
                       "factor_nonzeros": solver.factor_nonzeros, "factor_flops": solver.factor_flops}
                results.append(row)
                print(f"{name:42s} {body_name:10s} {projection:12s} 1 it {row['ms_one_iteration_call']:7.1f} ms  "
                      f"per it {row['ms_per_iteration']:6.1f} ms (CPU {row['cpu_ms_per_iteration']:6.1f})  "
                      + " ".join(f"{s} {v:.1f}" for s, v in row["stages_ms_per_iteration"].items()), flush=True)
        del solver
    return {"results": results, "comparisons": comparisons, "repeats": repeats}


def markdown(info: dict, data: dict) -> str:
    lines = ["# Newton as a training teacher: what an iteration costs", "",
             f"Measured by `tools/bench_newton.py` on {info['date']}: {info['cpu']}, {info['cores']} cores "
             f"(shared: load average {info['load_average_at_start']:.1f} at the start, "
             f"{info['load_average_at_end']:.1f} at the end), one thread, through the Python binding; median of "
             f"{data['repeats']} calls. The frame start is three converged Newton frames of the garment falling "
             "onto the still body from rest; every call starts at the shipped network's prediction x_pred of the "
             "next frame (`start=`). *Per iteration*: a call capped at 3 iterations, divided by 3 (the start's "
             "contact query and gradient included). *One-iteration call*: the whole price of one Newton step "
             "from x_pred. *Gap closed*: the share of E(x_pred) − E* removed after 1 and 3 iterations (E* the "
             "frame's converged optimum).", "",
             "| garment | unknowns | body | bending | 1-iteration call, ms | per iteration, ms | per iteration, CPU ms "
             "| contacts | gradient | Hessian | factorise | solve | line search | conversion | gap closed 1 / 3 it |",
             "|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in data["results"]:
        s = r["stages_ms_per_iteration"]
        gap = (f"{r['gap_closed_1']:.3f} / {r['gap_closed_3']:.3f}" if r["gap_closed_1"] is not None else "–")
        lines.append(f"| {r['garment']} | {r['unknowns']:,} | {r['body']} | {r['bending_projection']} | "
                     f"{r['ms_one_iteration_call']:.1f} | {r['ms_per_iteration']:.1f} | {r['cpu_ms_per_iteration']:.1f} | "
                     + " | ".join(f"{s[k]:.2f}" for k in STAGES) + f" | {gap} |")
    def row(garment_prefix, body, projection):
        return next((r for r in data["results"] if r["garment"].startswith(garment_prefix) and r["body"] == body
                     and r["bending_projection"] == projection), None)

    gn, eig = row("training", "still body", "gauss_newton"), row("training", "still body", "eigen")
    gn_free, eig_free = row("training", "no body", "gauss_newton"), row("training", "no body", "eigen")
    if gn and eig:
        s, e = gn["stages_ms_per_iteration"], eig["stages_ms_per_iteration"]
        lines += ["", "## Reading", "",
                  f"On the training t-shirt on the still body, an iteration with `bending_projection='gauss_newton'` "
                  f"costs {gn['ms_per_iteration']:.1f} ms ({gn['cpu_ms_per_iteration']:.1f} ms of CPU): the "
                  f"factorisation {s['factorize']:.1f}, the Hessian {s['hessian']:.1f}, the contact queries "
                  f"{s['contacts']:.1f}, energy and gradient {s['gradient']:.1f}, the solve {s['solve']:.1f}, the "
                  f"line search {s['line_search']:.1f} and the binding's conversions {s['conversion']:.2f}. With the "
                  f"eigenvalue projection (the default) the Hessian alone takes {e['hessian']:.1f} ms: a 9×9 "
                  "eigenproblem per hinge. After 1 and 3 iterations the two close "
                  f"{gn['gap_closed_1']:.3f} / {gn['gap_closed_3']:.3f} (Gauss–Newton) and "
                  f"{eig['gap_closed_1']:.3f} / {eig['gap_closed_3']:.3f} (eigen) of the gap to the optimum"
                  + (f"; without the body {gn_free['gap_closed_1']:.3f} / {gn_free['gap_closed_3']:.3f} and "
                     f"{eig_free['gap_closed_1']:.3f} / {eig_free['gap_closed_3']:.3f}, where the eigenvalue "
                     "projection gains more in the first iteration" if gn_free and eig_free else "")
                  + ". On a shared machine the wall time includes waiting for a core; the CPU time does not.", "",
                  "What is kept from frame to frame: the garment's rest constants, the lower triangle of the "
                  "Hessian's pattern with every element entry's slot in it, the gradient, trial, step and contact "
                  "buffers, and CHOLMOD's symbolic analysis (`Newton.analyses` stays 1); the body's BVH is the "
                  "caller's `BodyQuery`, built once for a still body. What each iteration still pays for is the "
                  "numeric factorisation: the bending stencil couples every vertex to the far vertices of its "
                  f"hinges, and the factor of the {gn['unknowns']:,}-unknown system has "
                  f"{gn['factor_nonzeros'] / 1e6:.2f} M non-zeros and costs {gn['factor_flops'] / 1e6:.0f} MFlop "
                  "(CHOLMOD's analysis, which tries AMD and METIS and keeps the ordering with the least fill), "
                  f"{gn['factor_flops'] / 1e6 / s['factorize']:.1f} GFlop/s at the measured factorisation time."]
    for c in data.get("comparisons", []):
        a, b = c["this build"], c["baseline"]
        lines += ["", f"**Against {data.get('baseline_name') or 'the baseline build'}**, the same call both can "
                  f"answer ({c['garment']}, {c['body']}, start {c['start']}, {c['bending_projection']} projection, "
                  "measured in the same run, one after the other):", "",
                  "| build | 1-iteration call, ms | per iteration, ms | per iteration, CPU ms |", "|---|---:|---:|---:|",
                  f"| baseline | {b['one_iteration_call_ms']:.1f} | {b['ms_per_iteration']:.1f} | "
                  f"{b['cpu_ms_per_iteration']:.1f} |",
                  f"| this build | {a['one_iteration_call_ms']:.1f} | {a['ms_per_iteration']:.1f} | "
                  f"{a['cpu_ms_per_iteration']:.1f} |"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--no-write", action="store_true", help="print the table only")
    parser.add_argument("--baseline", metavar="DIR", help="folder holding an earlier build's pb4u_cpp module, "
                        "timed on the same frame from the default start (its revision: --baseline-name)")
    parser.add_argument("--baseline-name", default="", help="what the baseline build is, for the document")
    parser.add_argument("--render", action="store_true", help="rewrite docs/NEWTON_SPEED.md from docs/newton_speed.json")
    args = parser.parse_args(argv)
    if args.render:
        saved = json.loads((ROOT / "docs" / "newton_speed.json").read_text())
        (ROOT / "docs" / "NEWTON_SPEED.md").write_text(markdown(saved.pop("machine"), saved))
        return 0
    info = machine()
    data = bench(args.repeats, args.baseline)
    data["baseline_name"] = args.baseline_name
    info["load_average_at_end"] = os.getloadavg()[0]
    text = markdown(info, data)
    print(text)
    if not args.no_write:
        (ROOT / "docs" / "newton_speed.json").write_text(json.dumps({"machine": info, **data}, indent=1) + "\n")
        (ROOT / "docs" / "NEWTON_SPEED.md").write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
