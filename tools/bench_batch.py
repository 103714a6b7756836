#!/usr/bin/env python3
"""Batch runs on Ray against a plain sequential loop of pb4u_sim, on the same catalogue, in one run.

    .venv/bin/python tools/bench_batch.py --repeats 3 --json docs/bench_batch.json

The catalogue: the sample shirt (assets/shirt.obj) on the sample body (assets/body.glb), four
motions × the network with 5 and with 10 block descent sweeps a frame, 5 frames each (8 runs). Each way of
running it starts from an empty output folder:
  - `loop`: `pb4u_sim --scene RUN.toml --out RUN.h5 --threads 1` for each run, one after another;
  - `batch-1`, `batch-2`: `python -m pb4u.batch --workers 1|2` (its Ray start included).
It also times the start and stop of a local Ray alone, and the overhead per task: a catalogue of
32 one-frame runs of a 25-vertex sheet, whose batch time per run minus the runs' own time (as
their records give it) is what Ray and the batch add to each task. Medians of --repeats. Writes
docs/BATCH.md and, with --json, the numbers. Run it with nothing else busy on the machine.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))
from pb4u.machine import describe  # noqa: E402

SIM = ROOT / "build" / "bin" / "pb4u_sim"


def env() -> dict:
    build_python = ROOT / "build" / "python"
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(build_python), str(ROOT / "python")]),
                OMP_NUM_THREADS="1", PB4U_NUM_THREADS="1")


def write_catalogs(folder: Path) -> tuple[Path, Path]:
    main = folder / "shirts.toml"
    main.write_text(f'[grid]\n"garment.mesh" = ["{ROOT / "assets" / "shirt.obj"}"]\n'
                    f'"body.mesh" = ["{ROOT / "assets" / "body.glb"}"]\n'
                    '"body.motion" = ["walk", "squat", "arm_raise", "jump"]\n'
                    '"simulation.refine" = [5, 10]\n"simulation.frames" = [5]\n')
    import numpy as np
    sys.path.insert(0, str(ROOT / "build" / "python"))
    import pb4u_cpp
    u = np.linspace(-0.1, 0.1, 5, dtype=np.float32)
    x, z = np.meshgrid(u, u)
    v = np.stack([x.ravel(), np.ones(25, np.float32), z.ravel()], 1)
    faces = [[i * 5 + j, i * 5 + j + 5, i * 5 + j + 1] for i in range(4) for j in range(4)]
    faces += [[i * 5 + j + 1, i * 5 + j + 5, i * 5 + j + 6] for i in range(4) for j in range(4)]
    pb4u_cpp.save_obj(folder / "tiny.obj", v, np.asarray(faces, np.int32))
    tiny = folder / "tiny.toml"
    tiny.write_text('[grid]\n"garment.mesh" = ["tiny.obj"]\n"simulation.frames" = [1]\n'
                    f'"simulation.fps" = [{", ".join(str(30 + i) for i in range(32))}]\n"simulation.refine" = [0]\n')
    return main, tiny


def timed(command: list[str], **kw) -> float:
    t0 = time.perf_counter()
    subprocess.run(command, check=True, env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, **kw)
    return time.perf_counter() - t0


def batch(catalog: Path, out: Path, workers: int) -> float:
    shutil.rmtree(out, ignore_errors=True)
    seconds = timed([sys.executable, "-m", "pb4u.batch", "--catalog", str(catalog), "--out", str(out),
                     "--workers", str(workers), "--quiet"])
    failed = [p.name for p in out.glob("*.json") if json.loads(p.read_text())["status"] != "done"]
    if failed:
        raise SystemExit(f"bench_batch: runs failed in {out}: {failed}")
    return seconds


def loop(catalog: Path, out: Path) -> float:
    """pb4u_sim on each run's scene, one after another (the scenes as the batch writes them)."""
    from pb4u.catalog import Catalog
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    cat = Catalog(catalog)
    scenes = []
    for run in cat.runs:
        path = out / f"{run.name}.toml"
        path.write_text(run.scene_text())
        scenes.append((path, out / f"{run.name}.h5"))
    t0 = time.perf_counter()
    for scene, h5 in scenes:
        subprocess.run([str(SIM), "--scene", str(scene), "--out", str(h5), "--threads", "1", "--quiet"], check=True,
                       env=env())
    return time.perf_counter() - t0


def ray_start(workers: int) -> float:
    probe = f"import ray; ray.init(num_cpus={workers}, include_dashboard=False, logging_level='ERROR'); ray.shutdown()"
    return timed([sys.executable, "-c", probe])


def task_seconds(out: Path) -> list[float]:
    return [json.loads(p.read_text())["seconds"] for p in out.glob("*.json")]


def render(result: dict, md: Path) -> None:
    med, runs, repeats = result["seconds"], result["runs"], result["repeats"]
    tiny_runs = 32
    table = [
        "| way | wall s (median) | runs / minute | speed against the loop | wall s less the Ray start |",
        "|---|---|---|---|---|",
    ]
    start = {"loop": 0.0, "batch-1": med["ray-start-1"], "batch-2": med["ray-start-2"]}
    for k, label in (("loop", "sequential loop of `pb4u_sim`"), ("batch-1", "`pb4u.batch --workers 1`"),
                     ("batch-2", "`pb4u.batch --workers 2`")):
        ratio = med["loop"] / med[k]
        table.append(f"| {label} | {med[k]:.1f} | {60 * runs / med[k]:.1f} | {ratio:.2f}× | {med[k] - start[k]:.1f} |")
    text = f"""# Batch runs: Ray against a loop of pb4u_sim

Measured with `.venv/bin/python tools/bench_batch.py --repeats {repeats}` on {result['machine']},
{result['date']}, with nothing else running. Medians of {repeats} repeats.

The catalogue: the sample shirt (assets/shirt.obj, 5,537 vertices) on the sample body (assets/body.glb),
walk, squat, arm_raise and jump × the network with 5 and with 10 block descent sweeps a frame, 5 frames
each: {runs} runs, each with one thread. Every way starts from an empty output folder and writes one
.h5 per run; the batch times include starting a local Ray.

{chr(10).join(table)}

- Starting and stopping a local Ray alone: {med['ray-start-1']:.1f} s with 1 CPU, {med['ray-start-2']:.1f} s with 2.
- Overhead per task: {result['overhead_per_task_ms']:.0f} ms. A catalogue of 32 one-frame runs of a 25-vertex sheet took
  {med['tiny-batch-1']:.1f} s with one worker; less the Ray start, that is
  {1000 * (med['tiny-batch-1'] - med['ray-start-1']) / tiny_runs:.0f} ms a run, of which the run itself (its record's
  time: reading the scene and the weights, the frame, the .h5) is {1000 * med['tiny-task']:.0f} ms.

What it means: the batch pays the Ray start once (about 6 s here) and a fixed cost per task. On this
2-core machine 2 workers run {result['ratio_to_loop']['batch-2']:.2f}× as many runs a minute as the loop, start included, and
{med['loop'] / (med['batch-2'] - med['ray-start-2']):.2f}× less the start: short of 2× because Ray's own processes (its
scheduler and object store) share the two cores with the runs. A catalogue of longer runs or a machine with
more cores pays the start less; on a cluster the runs spread over its nodes the same way (README, "Catalogues").
"""
    md.write_text(text)
    print(text)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", help="also write the numbers here")
    parser.add_argument("--md", default=str(ROOT / "docs" / "BATCH.md"))
    parser.add_argument("--render", help="only write the document again from this --json file")
    args = parser.parse_args()
    if args.render:
        result = json.loads(Path(args.render).read_text())
        render(result, Path(args.md))
        return 0
    work = Path(tempfile.mkdtemp(prefix="pb4u_bench_batch_"))
    main_cat, tiny_cat = write_catalogs(work)
    runs = 8
    rows: dict[str, list[float]] = {"loop": [], "batch-1": [], "batch-2": [], "ray-start-1": [], "ray-start-2": [],
                                    "tiny-batch-1": [], "tiny-task": []}
    for r in range(args.repeats):
        rows["loop"].append(loop(main_cat, work / "loop"))
        rows["batch-1"].append(batch(main_cat, work / "b1", 1))
        rows["batch-2"].append(batch(main_cat, work / "b2", 2))
        rows["ray-start-1"].append(ray_start(1))
        rows["ray-start-2"].append(ray_start(2))
        rows["tiny-batch-1"].append(batch(tiny_cat, work / "tiny", 1))
        rows["tiny-task"].append(statistics.median(task_seconds(work / "tiny")))
        print(f"repeat {r + 1}/{args.repeats}: " + ", ".join(f"{k} {v[-1]:.2f} s" for k, v in rows.items()),
              file=sys.stderr)
    med = {k: statistics.median(v) for k, v in rows.items()}
    tiny_runs = 32
    overhead = (med["tiny-batch-1"] - med["ray-start-1"]) / tiny_runs - med["tiny-task"]
    result = {
        "machine": describe(), "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "repeats": args.repeats, "runs": runs, "seconds": med, "all": rows,
        "runs_per_minute": {k: 60.0 * runs / med[k] for k in ("loop", "batch-1", "batch-2")},
        "ratio_to_loop": {k: med["loop"] / med[k] for k in ("batch-1", "batch-2")},
        "overhead_per_task_ms": 1000.0 * overhead,
    }
    render(result, Path(args.md))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
