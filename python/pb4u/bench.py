"""The engine benchmark's workers, each run in its own process so that its peak memory is its own:
the C++ engine (`cpp`: pb4u_cpp.Simulator on a still body, optionally refined), the torch reference
(`torch`) and the machine's SGEMM throughput (`sgemm`). `run_worker` starts one and returns its
JSON; tools/bench_engine.py (docs/BENCHMARKS.md) and the speed gate (pb4u.gates) use it.

    python -m pb4u.bench --worker cpp --threads 2 --frames 10 --warmup 3 --scene SCENE.npz --weights W.h5 [--refine N]

SCENE.npz holds rest, faces, body and body_faces.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

STAGES = ("contact", "features", "encoders", "propagation", "mgn", "decoder", "integrate")


def peak_rss_mb() -> float:
    """This process's own peak resident memory (VmHWM: unlike ru_maxrss it does not carry the
    parent's peak across fork and exec)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def load_scene(path: str):
    data = np.load(path)
    return (np.ascontiguousarray(data["rest"], np.float32), np.ascontiguousarray(data["faces"], np.int32),
            np.ascontiguousarray(data["body"], np.float32), np.ascontiguousarray(data["body_faces"], np.int32))


def worker_cpp(args) -> dict:
    import pb4u_cpp
    pb4u_cpp.set_num_threads(args.threads)
    rest, faces, body, body_faces = load_scene(args.scene)
    # timing, not stability; the limits of pb4u.simulate.GUARD_OFF, spelt out: this worker stays free of torch
    sim = pb4u_cpp.Simulator(args.weights, rest, faces, max_stretch=0, max_speed=0, drift_frames=0,
                             refine=args.refine)
    query = pb4u_cpp.BodyQuery(body, body_faces)   # a still body: one index, built once
    x, prev = rest.copy(), rest.copy()
    nxt = np.empty_like(rest)
    totals, stages, world = [], {s: [] for s in STAGES}, []
    for t in range(args.warmup + args.frames):
        t0 = time.perf_counter()
        sim.step(x, prev, body=query, body_next=body, out=nxt)
        elapsed = (time.perf_counter() - t0) * 1e3
        prev, x, nxt = x, nxt, prev
        if t >= args.warmup:
            totals.append(elapsed)
            for s, ms in sim.timings.items():
                if s in stages:
                    stages[s].append(ms)
            world.append(sim.world_edges)
    mlp_stages = ("encoders", "mgn", "decoder")
    mlp_ms = float(sum(np.median(stages[s]) for s in mlp_stages))
    flops = float(np.median([sim.dense_flops(w) for w in world]))
    return {"cpp_ms": float(np.median(totals)), "stage_ms": {s: float(np.median(v)) for s, v in stages.items() if v},
            "K": sim.k, "vertices": int(len(rest)), "triangles": int(len(faces)), "world_edges": int(np.median(world)),
            "dense_flops": flops, "mlp_ms": mlp_ms, "gflops": flops / (mlp_ms * 1e6),
            "parameters": sim.parameter_count, "peak_rss_mb": peak_rss_mb(), "finite": bool(np.isfinite(x).all())}


def worker_torch(args) -> dict:
    import torch
    import pb4u_cpp
    from pb4u.graph import GarmentGraph
    from pb4u.physics import Material
    from pb4u.simulate import world_edges
    from pb4u.weights import load_weights
    torch.set_num_threads(args.threads)
    pb4u_cpp.set_num_threads(args.threads)
    rest, faces, body, body_faces = load_scene(args.scene)
    model, _ = load_weights(args.weights)
    model.eval()
    graph = GarmentGraph.build(rest, faces)
    query = pb4u_cpp.BodyQuery(body, body_faces)
    x = torch.as_tensor(rest.copy())
    prev = x.clone()
    acc = torch.tensor([0.0, -9.81, 0.0])
    pinned = torch.zeros(len(rest), dtype=torch.bool)
    totals = []
    with torch.no_grad():
        for t in range(args.warmup + args.frames):
            t0 = time.perf_counter()
            world, _ = world_edges(query, body_faces, body, body, x, model.config.contact_radius)
            update = model(graph, x, prev, 1 / 30, acc, Material(), 0.5, pinned, world)
            x, prev = x + (x - prev) + update, x
            elapsed = (time.perf_counter() - t0) * 1e3
            if t >= args.warmup:
                totals.append(elapsed)
    return {"torch_ms": float(np.median(totals)), "K": model.steps_for(graph), "peak_rss_mb": peak_rss_mb()}


def worker_sgemm(args) -> dict:
    import torch
    torch.set_num_threads(args.threads)
    n = 2048
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    times = []
    for _ in range(10):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return {"sgemm_gflops": 2 * n**3 / np.median(times) / 1e9}


def run_worker(kind: str, args, **extra) -> dict:
    cmd = [sys.executable, "-m", "pb4u.bench", "--worker", kind, "--threads", str(args.threads), "--frames",
           str(args.frames), "--warmup", str(args.warmup)]
    for key, value in extra.items():
        cmd += ["--" + key, str(value)]
    # numpy's own BLAS threads would spin next to the engines' threads
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads), PB4U_NUM_THREADS=str(args.threads),
               OPENBLAS_NUM_THREADS="1")
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if out.returncode != 0:
        raise SystemExit(f"pb4u.bench: the {kind} worker failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pb4u.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--worker", choices=["cpp", "torch", "sgemm"], required=True)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--frames", type=int, default=20, help="timed frames")
    p.add_argument("--warmup", type=int, default=3, help="untimed frames first")
    p.add_argument("--scene", help="SCENE.npz (cpp, torch)")
    p.add_argument("--weights", help="weight file (cpp, torch)")
    p.add_argument("--refine", type=int, default=0, help="cpp: block descent sweeps after each step")
    args = p.parse_args(argv)
    result = {"cpp": worker_cpp, "torch": worker_torch, "sgemm": worker_sgemm}[args.worker](args)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
