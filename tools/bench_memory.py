#!/usr/bin/env python3
"""Peak memory of pb4u_sim against the number of frames: the outputs stream each frame into their
files as it is simulated, so the peak resident set must stay flat with the frame count.

    .venv/bin/python tools/bench_memory.py --frames 100,1000,2000 --json docs/memory.json

Runs the sample shirt on the sample body (the network alone, one thread, no divergence guard, so
that every frame count runs to its end) with a PC2 and an HDF5 output and the statistics JSON, and
reads each run's peak RSS from the kernel (resource.getrusage of the finished child). Prints the
table and writes docs/MEMORY.md (and, with --json, the rows).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))


def peak_rss_mib(args: list[str]) -> float:
    """Runs one child and returns its peak resident set in MiB."""
    pid = os.fork()
    if pid == 0:   # the child: only pb4u_sim, so that ru_maxrss is its own
        try:
            os.execv(args[0], args)
        finally:
            os._exit(127)
    _, status, usage = os.wait4(pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"pb4u_sim failed: {' '.join(args)}")
    return usage.ru_maxrss / 1024.0   # kB on Linux


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", default="100,1000,2000", help="comma-separated frame counts")
    p.add_argument("--json", help="write the rows as JSON")
    p.add_argument("--out", default=str(ROOT / "docs" / "MEMORY.md"))
    args = p.parse_args(argv)
    from pb4u.machine import describe
    sim = ROOT / "build" / "bin" / "pb4u_sim"
    frames = [int(x) for x in args.frames.split(",") if x]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in frames:
            out = Path(tmp)
            cmd = [str(sim), "--garment", str(ROOT / "assets" / "shirt.obj"), "--body", str(ROOT / "assets" / "body.obj"),
                   "--frames", str(n), "--threads", "1", "--refine", "0", "--max-stretch", "0", "--max-speed", "0",
                   "--drift-frames", "0", "--quiet", "--out", str(out / "run.pc2"), "--out", str(out / "run.h5"),
                   "--stats-json", str(out / "stats.json")]
            rss = peak_rss_mib(cmd)
            size = sum(f.stat().st_size for f in out.iterdir()) / 2**20
            rows.append({"frames": n, "peak_rss_mib": round(rss, 1), "outputs_mib": round(size, 1)})
            print(f"{n:>6} frames: peak RSS {rss:7.1f} MiB, outputs {size:7.1f} MiB", flush=True)
    base = rows[0]["peak_rss_mib"]
    when = datetime.date.today().isoformat()
    command = "tools/bench_memory.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = ["# Peak memory against the number of frames", "",
             f"Measured {when} on {describe()} with `{command}`.", "",
             "The sample shirt (5,537 vertices) on the sample body, the network alone, 1 thread, a PC2 and an HDF5 "
             "output and the statistics JSON; peak resident set of the pb4u_sim process (getrusage). The frames "
             "stream into the outputs as they are simulated, so the peak should not grow with the frame count "
             "(the outputs on disk do).", "",
             "| frames | peak RSS MiB | vs the first row | outputs on disk MiB |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['frames']} | {r['peak_rss_mib']:.1f} | {r['peak_rss_mib'] / base:.3f}× | {r['outputs_mib']:.1f} |")
    worst = max(r["peak_rss_mib"] for r in rows) / base
    lines += ["", f"Largest peak over the first row's: {worst:.3f}× (target: within 1.15×) — "
              f"{'met' if worst <= 1.15 else 'MISSED'}.", ""]
    tmp = Path(args.out).with_suffix(".tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, args.out)
    if args.json:
        jt = Path(args.json).with_suffix(".tmp")
        jt.write_text(json.dumps({"date": when, "machine": describe(), "command": command, "rows": rows}, indent=1) + "\n")
        os.replace(jt, args.json)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
