#!/usr/bin/env python3
"""The C++ engine against the torch reference: same weights, same scene, same machine, same run.

    .venv/bin/python tools/bench_engine.py --levels 1,2,3,4 --frames 20 --json docs/benchmarks.json

For each level (the t-shirt at Lv1–Lv4 on the still sample body) and each model (`default`: the
shipped weights; `paper`: random weights of the paper's size, latent 128, 2 hidden layers, 15 MGN
layers) it times `--frames` frames after `--warmup` frames in the C++ engine and in torch (eager,
float32, no_grad, body contact through pb4u_cpp as in the reference rollout), both with
`--threads` threads, each in its own process so that peak memory is the engine's own. It also
measures the machine's SGEMM throughput (torch.matmul, 2048², same threads) and reports the
dense layers' FLOP rate against it. Writes docs/BENCHMARKS.md and, with --json, one row per
level and model. Then block descent (the sweeps of `--refine N`): the median ms of one sweep and of
one iteration at each level, with the targets for it (tools/bench_vbd.py studies it in full).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))
from pb4u.bench import STAGES, run_worker  # noqa: E402  (the workers, each in its own process)
from pb4u.catalog import write_atomic  # noqa: E402
sys.path.insert(0, str(ROOT / "tools"))
from bench_vbd import TARGET_MS as VBD_TARGET_MS  # noqa: E402  (one block descent iteration on 2 cores)
TARGET_MS = {("default", 1): 30.0, ("default", 4): 150.0}
PAPER_SIZE = {"latent": 128, "hidden_layers": 2, "mgn_layers": 15}


def paper_weights(path: Path, l_base: float) -> None:
    """Random weights of the paper's size (timing only), with a non-zero decoder."""
    import torch
    from pb4u.model import ModelConfig, Pb4uModel
    from pb4u.weights import save_weights
    torch.manual_seed(0)
    model = Pb4uModel(ModelConfig(l_base=l_base, **PAPER_SIZE))
    with torch.no_grad():
        model.decoder[-1].weight.normal_(0.0, 0.01)
    save_weights(model, path, {"note": "random weights of the paper's size, for timing"})


def make_scenes(levels, folder: Path) -> dict[int, str]:
    import pb4u_cpp
    from pb4u._paths import asset_path
    from pb4u.assets.garments import LEVELS, make_garment
    body = pb4u_cpp.load_mesh(str(asset_path("body.obj")))
    out = {}
    for level in levels:
        v, f, _ = make_garment("tshirt", LEVELS[level])
        path = folder / f"lv{level}.npz"
        np.savez(path, rest=v, faces=f, body=body.vertices, body_faces=body.faces)
        out[level] = str(path)
    return out


def machine() -> str:
    from pb4u.machine import describe
    return describe()


def write_markdown(rows, sgemm, args, path: Path, command: str, vbd: list[dict] | None = None,
                   when: tuple[str, str] | None = None) -> None:
    """docs/BENCHMARKS.md from the rows; `when`: the (date, machine) of the run (default: today, here)."""
    date, where = when or (datetime.date.today().isoformat(), machine())
    lines = [
        "# Engine benchmark: libpb4u against the torch reference", "",
        f"Measured {date} on {where}, with `{command}`.", "",
        f"Both engines with {args.threads} threads, the same weights and the same scene (the t-shirt at each level "
        "on the still sample body, 30 fps, gravity, cotton), each in its own process; median of "
        f"{args.frames} frames after {args.warmup} warm-up frames. `default` is the shipped weight file's network "
        "alone (`--refine 0`; its 20 sweeps a frame are timed in the block descent section below); `paper` is "
        "random weights of the paper's size (latent 128, 2 hidden layers, 15 MGN layers). torch is eager float32 "
        "under no_grad, with its body contact from pb4u_cpp as in the reference rollout.", "",
        f"SGEMM peak on this machine in this run (torch.matmul 2048², {args.threads} threads): "
        f"**{sgemm:.0f} GFLOP/s**.", "",
        "| level | model | triangles | K | C++ ms | torch ms | speed-up | MLP GFLOP/s | of SGEMM | peak RSS C++ MB | "
        "peak RSS torch MB |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| Lv{r['level']} | {r['model']} | {r['triangles']} | {r['K']} | {r['cpp_ms']:.1f} | "
                     f"{r['torch_ms']:.1f} | {r['ratio']:.1f}× | {r['gflops']:.0f} | {100 * r['gflops'] / sgemm:.0f}% | "
                     f"{r['peak_rss_mb']:.0f} | {r['torch_peak_rss_mb']:.0f} |")
    lines += ["", "Per stage (C++, median ms per frame):", "",
              "| level | model | " + " | ".join(STAGES) + " |", "|---|---|" + "---|" * len(STAGES)]
    for r in rows:
        lines.append(f"| Lv{r['level']} | {r['model']} | " +
                     " | ".join(f"{r['stage_ms'][s]:.2f}" if s in r["stage_ms"] else "—" for s in STAGES) + " |")
    lines += ["", "Cost per vertex and propagation step (C++ ms per frame / (V·K), ns), to check that the cost grows "
              "no faster than vertices × K:", "", "| model | " + " | ".join(f"Lv{r['level']}" for r in rows
                                                                               if r["model"] == rows[0]["model"]) + " |",
              "|---|" + "---|" * len([r for r in rows if r["model"] == rows[0]["model"]])]
    for model in dict.fromkeys(r["model"] for r in rows):
        lines.append(f"| {model} | " + " | ".join(f"{1e6 * r['cpp_ms'] / (r['vertices'] * max(r['K'], 1)):.0f}"
                                                   for r in rows if r["model"] == model) + " |")
    lines += vbd_lines(vbd or [])
    lines += ["", "## Targets", ""]
    checks = targets(rows, sgemm) + vbd_targets(vbd or [])
    for check in checks:
        lines.append(f"- {check}")
    missed = " ".join(checks)
    notes = []
    if "MISSED: MLP phases" in missed:
        notes.append("MLP phases below half of SGEMM: the shipped default's layers are 32 wide, so each GEMM is "
                     "(rows × 32)·(32 × 32), a tenth of the work per byte of a square SGEMM; these phases also "
                     "include the gathers of projected node rows per edge, the LayerNorms and the sums per receiver. "
                     "The paper-size model's 128-wide layers reach a much larger share.")
    if "MISSED: at least 3×" in missed:
        notes.append("Less than 3× faster than torch: at the paper's size both engines spend most of a frame in "
                     "large dense GEMMs, where torch's MKL runs close to the SGEMM peak; the engine saves the "
                     "concatenations and two thirds of every first layer's edge work, which bounds its lead at the "
                     "coarse levels. Its lead grows with the level, where torch's gathers and scatters dominate.")
    if "MISSED: shipped default" in missed:
        notes.append("A per-frame time above the target: see the per-stage table; contact and propagation grow "
                     "with the level, and timings on this shared machine vary from run to run (the same sweeps "
                     "have taken about 2.5 times as long at one time as at another within an hour, docs/BLOCK_DESCENT.md).")
    if "MISSED: one block descent iteration" in missed:
        notes.append("Block descent's iteration above its target: bending is about two thirds of a sweep, and each "
                     "vertex's solve measures its faces and hinges twice (derivatives, then the energy check at "
                     "the trial position); docs/BLOCK_DESCENT.md says where the time goes and what was tried.")
    if notes:
        lines += ["", "## Why targets are missed", ""] + [f"- {n}" for n in notes]
    write_atomic(path, "\n".join(lines) + "\n")


def vbd_rows(levels, threads: int, sweeps: int = 20, repeats: int = 3, rounds_of: int = 7) -> list[dict]:
    """One row per level for block descent (`--refine N`'s sweeps, tools/bench_vbd.py's frame: the frame
    after one converged Newton frame from rest): the median ms of one sweep and of one whole
    iteration with Chebyshev acceleration, by the solver's own clock, over `repeats` steps of `sweeps`,
    the median of `rounds_of` such rounds."""
    import pb4u_cpp
    from bench_vbd import make_frame, median_of_rounds, sample_body, time_step, timed_steps
    body = sample_body()
    query = pb4u_cpp.BodyQuery(*body)
    pb4u_cpp.set_num_threads(threads)
    rho = pb4u_cpp.BlockDescent.default_chebyshev_rho
    frames = {level: make_frame(level, body, 200) for level in levels}   # Newton first, all of it
    solvers = {}
    for level in levels:
        rest, faces, x0, x1, _ = frames[level]
        solvers[level] = (pb4u_cpp.BlockDescent(rest, faces), x1, np.ascontiguousarray(x1 - x0, np.float32))
        time_step(*solvers[level], query, sweeps, rho, 3)   # warm-up
    timed = median_of_rounds({level: (lambda level=level: timed_steps(*solvers[level], query, sweeps, rho, repeats))
                              for level in levels}, rounds_of)
    out = []
    for level in levels:
        t = timed[level]
        out.append({"level": level, "vertices": len(frames[level][0]), "threads": threads, "sweeps": sweeps,
                    "repeats": repeats, "rounds": rounds_of, "sweep_ms": t["sweep"], "iteration_ms": t["iteration"], "step_ms": t["step"]})
        print(f"Lv{level} block descent: sweep {t['sweep']:.2f} ms, iteration {t['iteration']:.2f} ms", file=sys.stderr)
    return out


def vbd_in_own_process(levels, threads: int) -> list[dict]:
    """vbd_rows in a process of its own, as the engines run: torch, loaded here for the paper-size
    weights, keeps its own OpenMP threads, which would wait beside the solver's."""
    # one BLAS thread: Newton's factorisations (which make the frames) would otherwise leave
    # OpenBLAS threads spinning beside the sweeps that follow
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, __file__, "--vbd-worker", "--levels", ",".join(map(str, levels)),
                          "--threads", str(threads)], check=True, capture_output=True, text=True, env=env)
    sys.stderr.write(out.stderr)
    return json.loads(out.stdout.strip().splitlines()[-1])


def vbd_lines(rows: list[dict]) -> list[str]:
    if not rows:
        return []
    lines = ["", "## Block descent", "",
             f"One iteration of block descent (`pb4u_sim --refine N` runs N of them after each network step) with "
             f"{rows[0]['threads']} threads, on the frame after one converged Newton frame from rest (tools/bench_vbd.py's "
             f"frame, which docs/BLOCK_DESCENT.md studies in full), by the solver's own clock: the median over "
             f"{rows[0]['rounds']} rounds, the levels taken in turns, of the median over {rows[0]['sweeps']} "
             f"iterations of {rows[0]['repeats']} steps. *Iteration*: the sweep, the rigid shift before it, the Chebyshev "
             "step and, in the first 8, the body query.", "",
             "| level | vertices | sweep ms | iteration ms | ns per vertex and iteration | target ms |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        target = VBD_TARGET_MS.get(r["level"])
        lines.append(f"| Lv{r['level']} | {r['vertices']} | {r['sweep_ms']:.2f} | {r['iteration_ms']:.2f} | "
                     f"{1e6 * r['iteration_ms'] / r['vertices']:.0f} | " + (f"{target:.1f}" if target else "–") + " |")
    return lines


def vbd_targets(rows: list[dict]) -> list[str]:
    out = []
    for r in rows:
        limit = VBD_TARGET_MS.get(r["level"])
        if limit is not None:
            ok = r["iteration_ms"] <= limit and r["threads"] >= 2
            out.append(f"{'met' if ok else 'MISSED'}: one block descent iteration at most {limit:.1f} ms at Lv{r['level']} "
                       f"on 2 cores: {r['iteration_ms']:.2f} ms with {r['threads']} threads")
    if len(rows) > 1:
        first, last = (1e6 * r["iteration_ms"] / r["vertices"] for r in (rows[0], rows[-1]))
        out.append(f"{'met' if last <= 1.1 * first else 'MISSED'}: block descent's cost linear in vertices (within 10%): "
                   f"{first:.0f} ns a vertex at Lv{rows[0]['level']}, {last:.0f} ns at Lv{rows[-1]['level']}")
    return out


def targets(rows, sgemm) -> list[str]:
    out = []
    for r in rows:
        ok = r["ratio"] >= 3.0
        out.append(f"{'met' if ok else 'MISSED'}: at least 3× faster than torch at Lv{r['level']} ({r['model']}): "
                   f"{r['ratio']:.1f}×")
    for (model, level), limit in TARGET_MS.items():
        for r in rows:
            if r["model"] == model and r["level"] == level:
                ok = r["cpp_ms"] <= limit
                out.append(f"{'met' if ok else 'MISSED'}: shipped default at most {limit:.0f} ms per frame at Lv{level}: "
                           f"{r['cpp_ms']:.1f} ms")
    for r in rows:
        share = r["gflops"] / sgemm
        out.append(f"{'met' if share >= 0.5 else 'MISSED'}: MLP phases at 50% of SGEMM or more at Lv{r['level']} "
                   f"({r['model']}): {100 * share:.0f}%")
    for model in dict.fromkeys(r["model"] for r in rows):
        per = [r["cpp_ms"] / (r["vertices"] * max(r["K"], 1)) for r in rows if r["model"] == model]
        if len(per) > 1:
            ok = per[-1] <= per[0] * 1.1
            out.append(f"{'met' if ok else 'MISSED'}: cost growing no faster than vertices × K ({model}): "
                       f"{1e6 * per[0]:.0f} ns at the coarsest level, {1e6 * per[-1]:.0f} ns at the finest")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--levels", default="1,2,3,4", help="comma-separated resolution levels (1-4)")
    p.add_argument("--models", default="default,paper", help="default, paper or both")
    p.add_argument("--frames", type=int, default=20, help="timed frames per run")
    p.add_argument("--warmup", type=int, default=3, help="untimed frames first")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", help="write the rows: {'meta': the run, 'engine': one per level and model, "
                                  "'block_descent': one per level}")
    p.add_argument("--out", default=str(ROOT / "docs" / "BENCHMARKS.md"))
    p.add_argument("--no-vbd", action="store_true", help="leave out the block descent rows")
    p.add_argument("--vbd-worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--render", metavar="JSON", help="write --out again from a run's --json, without measuring")
    args = p.parse_args(argv)
    if args.render:
        data = json.loads(Path(args.render).read_text())
        meta = data["meta"]
        args.threads, args.frames, args.warmup = meta["threads"], meta["frames"], meta["warmup"]
        write_markdown(data["engine"], meta["sgemm_gflops"], args, Path(args.out), meta["command"],
                       data["block_descent"], (meta["date"], meta["machine"]))
        print(f"wrote {args.out}")
        return 0
    if args.vbd_worker:
        print(json.dumps(vbd_rows([int(x) for x in args.levels.split(",") if x], args.threads)))
        return 0

    from pb4u._paths import asset_path
    import pb4u_cpp
    levels = [int(x) for x in args.levels.split(",") if x]
    models = [m for m in args.models.split(",") if m]
    command = "tools/bench_engine.py " + " ".join(argv if argv is not None else sys.argv[1:])
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print(f"bench_engine: making the t-shirt at levels {levels} ...", file=sys.stderr)
        scenes = make_scenes(levels, tmp)
        weights = {"default": str(asset_path("pb4u_default.h5"))}
        if "paper" in models:
            l_base = pb4u_cpp.load_weights(weights["default"]).config.l_base
            paper_weights(tmp / "paper.h5", l_base)
            weights["paper"] = str(tmp / "paper.h5")
        sgemm = run_worker("sgemm", args)["sgemm_gflops"]
        print(f"SGEMM peak: {sgemm:.0f} GFLOP/s", file=sys.stderr)
        rows = []
        for level in levels:
            for model in models:
                c = run_worker("cpp", args, scene=scenes[level], weights=weights[model])
                t = run_worker("torch", args, scene=scenes[level], weights=weights[model])
                row = {"level": level, "model": model, "triangles": c["triangles"], "vertices": c["vertices"],
                       "K": c["K"], "cpp_ms": c["cpp_ms"], "torch_ms": t["torch_ms"],
                       "ratio": t["torch_ms"] / c["cpp_ms"], "gflops": c["gflops"], "sgemm_gflops": sgemm,
                       "peak_rss_mb": c["peak_rss_mb"], "torch_peak_rss_mb": t["peak_rss_mb"],
                       "stage_ms": c["stage_ms"], "world_edges": c["world_edges"], "parameters": c["parameters"],
                       "finite": c["finite"]}
                assert t["K"] == c["K"], "torch and C++ disagree on K"
                rows.append(row)
                print(f"Lv{level} {model:7s} tris {row['triangles']:6d} K {row['K']:3d}  C++ {row['cpp_ms']:8.1f} ms  "
                      f"torch {row['torch_ms']:8.1f} ms  {row['ratio']:5.1f}×  MLP {row['gflops']:5.0f} GFLOP/s "
                      f"({100 * row['gflops'] / sgemm:.0f}% of SGEMM)  RSS {row['peak_rss_mb']:.0f} MB")
    vbd = [] if args.no_vbd else vbd_in_own_process(levels, args.threads)
    write_markdown(rows, sgemm, args, Path(args.out), command, vbd)
    for line in targets(rows, sgemm) + vbd_targets(vbd):
        print(line)
    if args.json:
        meta = {"command": command, "date": datetime.date.today().isoformat(), "machine": machine(),
                "threads": args.threads, "frames": args.frames, "warmup": args.warmup, "sgemm_gflops": sgemm}
        write_atomic(Path(args.json), json.dumps({"meta": meta, "engine": rows, "block_descent": vbd}, indent=1) + "\n")
    print(f"wrote {args.out}" + (f" and {args.json}" if args.json else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
