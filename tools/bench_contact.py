#!/usr/bin/env python3
"""What substeps and the step filter cost: the demo scene (assets/shirt.obj on assets/body.glb's own
walk, looped) through `pb4u_sim` with block descent, Newton and the network refined by block
descent, each with and without the step filter, at several fixed substep counts and with the automatic ones.

    .venv/bin/python tools/bench_contact.py [--frames 60] [--threads 2] [--json docs/contact.json]

Per run: the median wall time of a frame, the step filter's median share of it (its own stage in
the run's statistics), and what the run did: the largest stretch and share of vertices inside the
body over its frames, and how many vertex positions the filter corrected. Run it with nothing else
on the machine. Writes docs/CONTACT.md.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: (label, pb4u_sim flags, frames or 0 for --frames)
ONE = ["--substep-motion", "0"]   # automatic substeps off: the count given (1 unless --substeps says more)
RUNS = (
    ("network alone", ["--refine", "0"], 0),
    ("network + 20 sweeps (the default: automatic substeps)", ["--refine", "20"], 0),
    ("network + 20 sweeps, one solve a frame", ["--refine", "20", *ONE], 0),
    ("network + 10 sweeps, filter off", ["--refine", "10", "--step-filter", "off", *ONE], 0),
    ("network + 10 sweeps", ["--refine", "10", *ONE], 0),
    ("vbd 10 sweeps, filter off", ["--solver", "vbd", "--vbd-iters", "10", "--step-filter", "off", *ONE], 0),
    ("vbd 10 sweeps", ["--solver", "vbd", "--vbd-iters", "10", *ONE], 0),
    ("vbd 10 sweeps, automatic substeps", ["--solver", "vbd", "--vbd-iters", "10"], 0),
    ("vbd 10 sweeps × 2 substeps", ["--solver", "vbd", "--vbd-iters", "10", "--substeps", "2", *ONE], 0),
    ("vbd 10 sweeps × 4 substeps", ["--solver", "vbd", "--vbd-iters", "10", "--substeps", "4", *ONE], 0),
    ("newton, filter off", ["--solver", "newton", "--newton-iters", "20", "--step-filter", "off", *ONE], 10),
    ("newton", ["--solver", "newton", "--newton-iters", "20", *ONE], 10),
    ("newton × 4 substeps", ["--solver", "newton", "--newton-iters", "20", "--substeps", "4", *ONE], 10),
)


def machine() -> str:
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor()) if Path("/proc/cpuinfo").exists() else ""
    return f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}"


def run(binary: Path, flags: list[str], frames: int, threads: int, work: Path) -> dict:
    stats = work / "stats.json"
    stats.unlink(missing_ok=True)
    cmd = [str(binary), "--garment", str(ROOT / "assets" / "shirt.obj"), "--body", str(ROOT / "assets" / "body.glb"),
           "--body-motion", "skeleton", "--loop-motion", "--frames", str(frames), "--threads", str(threads),
           "--quiet", "--max-stretch", "0", "--drift-stretch", "0", "--max-speed", "0",
           "--stats-json", str(stats), *flags]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        return {"error": p.stderr.strip().splitlines()[-1] if p.stderr.strip() else f"exit code {p.returncode}"}
    s = json.loads(stats.read_text())
    stage = s.get("stage_ms", {}).get("step_filter")
    return {"ms_per_frame": s["ms_per_frame"]["median"],
            "filter_ms": stage["median"] if isinstance(stage, dict) else stage,
            "stretch_max": s["stretch_max"], "penetration_max": s["penetration_max"],
            "corrections": s.get("step_filter_corrections"), "frames": s["frames"],
            "substeps": substeps_mean(s)}


def substeps_mean(stats: dict) -> float:
    """The mean solves a frame took: automatic substeps count each frame's, a fixed count is one number."""
    counts = stats.get("frame_substeps")
    if counts:
        return sum(int(n) * k for n, k in counts.items()) / sum(counts.values())
    return float(stats.get("substeps", 1))


def render(rows: list[dict], meta: dict) -> str:
    lines = ["# What substeps and the step filter cost", "",
             f"Measured {meta['date']} on {meta['machine']} with `{meta['command']}` ({meta['threads']} threads; "
             f"load average {meta['load_before']} before, {meta['load_after']} after).", "",
             "The demo scene: `assets/shirt.obj` (Lv1) on `assets/body.glb`'s own walk, looped, 30 fps, the guard "
             f"off; {meta['frames']} frames (Newton: 10). *ms/frame*: the median wall time of a frame; *filter ms*: "
             "the median time of the step filter in a frame (continuous collision of every vertex's path against "
             "the body's moving triangles, on each solve's start and result; it is part of the frame's time); "
             "*stretch* and *inside*: the largest edge stretch and share of vertices inside the body over the run; "
             "*corrected*: vertex positions the filter put back outside, over the run; *solves*: the mean solves "
             "a frame took (automatic substeps: one per 2.5 cm that the body, or the garment near it, moves in "
             "the frame).", "",
             "| run | ms/frame | solves | filter ms | stretch max | inside max | corrected |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['label']} | failed: {r['error']} | | | | | |")
            continue
        fms = "–" if r["filter_ms"] is None else f"{r['filter_ms']:.2f}"
        corr = "–" if r["corrections"] is None else str(r["corrections"])
        solves = f"{r['substeps']:.2f}" if r.get("substeps") is not None else "–"
        lines.append(f"| {r['label']} | {r['ms_per_frame']:.1f} | {solves} | {fms} | {r['stretch_max']:.3f} | "
                     f"{r['penetration_max']:.2%} | {corr} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--binary", default=str(ROOT / "build" / "bin" / "pb4u_sim"))
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=str(ROOT / "docs" / "contact.json"))
    p.add_argument("--out", default=str(ROOT / "docs" / "CONTACT.md"))
    p.add_argument("--render", action="store_true", help="only write the document again from the JSON")
    args = p.parse_args(argv)
    if args.render:
        data = json.loads(Path(args.json).read_text())
        Path(args.out).write_text(render(data["rows"], data["meta"]))
        return 0
    load_before = " ".join(f"{x:.2f}" for x in os.getloadavg())
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, flags, frames in RUNS:
            r = run(Path(args.binary), flags, frames or args.frames, args.threads, Path(tmp))
            r["label"] = label
            rows.append(r)
            print(f"{label:56s} " + (r["error"] if "error" in r else
                                     f"{r['ms_per_frame']:8.1f} ms/frame  filter {r['filter_ms']}  "
                                     f"stretch {r['stretch_max']:.3f}  inside {r['penetration_max']:.2%}"), flush=True)
    meta = {"date": datetime.date.today().isoformat(), "machine": machine(), "threads": args.threads,
            "frames": args.frames, "load_before": load_before,
            "load_after": " ".join(f"{x:.2f}" for x in os.getloadavg()),
            "command": "tools/bench_contact.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    for path, text in ((Path(args.json), json.dumps({"meta": meta, "rows": rows}, indent=1)),
                       (Path(args.out), render(rows, meta))):
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    print(f"wrote {args.out} and {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
