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
from pb4u._paths import asset_path  # noqa: E402

STAGES = ("contacts", "gradient", "hessian", "factorize", "solve", "line_search", "conversion")
TRAINING = {"collision_weight": 5e5, "collision_epsilon": 2e-3, "friction": 0.0}   # Newton's defaults, no friction input
PROJECTIONS = ("eigen", "gauss_newton")
GUARD_OFF = {"max_stretch": 0, "max_speed": 0, "drift_frames": 0}


def machine() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "threads": 1,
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
    sim = pb4u_cpp.Simulator(str(asset_path("pb4u_default.h5")), rest, faces, **GUARD_OFF)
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


def bench(repeats: int) -> dict:
    pb4u_cpp.set_num_threads(1)
    body = pb4u_cpp.load_mesh(str(asset_path("body.obj")))
    body_v, body_f = np.ascontiguousarray(body.vertices, np.float32), np.asarray(body.faces, np.int32)
    query = pb4u_cpp.BodyQuery(body_v, body_f)
    results = []
    for name, rest, faces in garments():
        solver = pb4u_cpp.Newton(rest, faces)
        x_t, v_t, x_pred = frame_start(solver, rest, faces, body_v, body_f, query)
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
                       "converged_iterations": star["iterations"], "converged": bool(star["converged"])}
                results.append(row)
                print(f"{name:42s} {body_name:10s} {projection:12s} 1 it {row['ms_one_iteration_call']:7.1f} ms  "
                      f"per it {row['ms_per_iteration']:6.1f} ms (CPU {row['cpu_ms_per_iteration']:6.1f})  "
                      + " ".join(f"{s} {v:.1f}" for s, v in row["stages_ms_per_iteration"].items()), flush=True)
        del solver
    return {"results": results, "repeats": repeats}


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
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--no-write", action="store_true", help="print the table only")
    args = parser.parse_args(argv)
    info = machine()
    data = bench(args.repeats)
    info["load_average_at_end"] = os.getloadavg()[0]
    text = markdown(info, data)
    print(text)
    if not args.no_write:
        (ROOT / "docs" / "newton_speed.json").write_text(json.dumps({"machine": info, **data}, indent=1) + "\n")
        (ROOT / "docs" / "NEWTON_SPEED.md").write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
