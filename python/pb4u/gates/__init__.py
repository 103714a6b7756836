"""The gates a weight file must pass before it ships as the default (docs/MODEL_GATES.md):
pb4u.gates.measure measures each gate, pb4u.gates.report runs them, prints the table and writes the
document; the command line is tools/model_gates.py (or python -m pb4u.gates).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from pb4u.gates.measure import *  # noqa: F401,F403
from pb4u.gates.measure import ROOT
from pb4u.gates.report import *  # noqa: F401,F403

def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", help="weight file (.h5) or training checkpoint (.pt) to measure")
    p.add_argument("--json", required=True, help="the gates as JSON (written; with --compare and no --weights, read)")
    p.add_argument("--md", default=str(ROOT / "docs" / "MODEL_GATES.md"), help="the document to (re)write")
    p.add_argument("--compare", metavar="OLD.json", help="print OLD and this run (or --json) side by side")
    p.add_argument("--only", default="", help="comma-separated gates to measure (the rest: not measured)")
    p.add_argument("--skip-slow", action="store_true",
                   help="leave out the gates of minutes (200-frame runs, the levels, the speed)")
    p.add_argument("--slow", action="store_true", help="also run the stability suite's GNN cases (~12 min)")
    p.add_argument("--stability-json", default="", metavar="STABILITY.json",
                   help="instead of running the suite (--slow), read the stability gate from tools/stability.py's rows "
                        "(docs/stability.json): every case with the measured method on these weights (by SHA-256)")
    p.add_argument("--study-json", default="", help="accuracy study (docs/accuracy_vs_time.json is the current "
                                                    "default's); without it the accuracy gate is not measured")
    p.add_argument("--results-json", default=str(ROOT / "docs" / "results.json"), help="pb4u.evaluate's rows")
    p.add_argument("--alone", default="", metavar="ALONE.json",
                   help="the gates of the same weights with --refine 0: where the refined default misses the speed "
                        "targets, the gates it passes and the network alone fails are the measured trade")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--refine", type=int, default=None,
                   help="measure the network followed by this many block descent sweeps a frame (pb4u_sim --refine N); "
                        "default: the weights' own (those the network was trained with); 0: the network alone")
    p.add_argument("--note", action="append", default=[], help="a paragraph for the document's notes")
    p.add_argument("--render", action="store_true",
                   help="only rewrite --md from --json (with --note: replacing the notes in both)")
    p.add_argument("--binary", default=str(ROOT / "build" / "bin" / "pb4u_sim"))
    p.add_argument("--work", default=str(ROOT / "data" / "model_gates"), help="where the built garments are kept")
    p.add_argument("--train-data", default=str(ROOT / "data" / "train.h5"))
    p.add_argument("--eval-data", default=str(ROOT / "data" / "eval.h5"))
    args = p.parse_args(argv)
    args.argv = list(argv if argv is not None else sys.argv[1:])
    if args.slow and args.skip_slow:
        p.error("--slow and --skip-slow contradict each other")
    if args.render:
        result = json.loads(Path(args.json).read_text())
        if args.note:
            result["notes"] = args.note
            write_atomic(Path(args.json), json.dumps(result, indent=1) + "\n")
        write_atomic(Path(args.md), document(result))
        print(f"wrote {args.md}")
        return 0
    if not args.weights:
        if not args.compare:
            p.error("--weights is required (or --compare OLD.json with an existing --json)")
        return compare(json.loads(Path(args.compare).read_text()), json.loads(Path(args.json).read_text()))
    selected = set(BY_NAME)
    if args.only:
        selected = {s.strip() for s in args.only.split(",") if s.strip()}
        unknown = selected - set(BY_NAME)
        if unknown:
            p.error(f"unknown gate(s) {', '.join(sorted(unknown))}; the gates: {', '.join(BY_NAME)}")
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    result = measure_all(args, selected)
    write_atomic(Path(args.json), json.dumps(result, indent=1) + "\n")
    write_atomic(Path(args.md), document(result))
    print(f"weights {result['weights']} (sha256 {result['sha256'][:12]}...)")
    print_table(table(result), ["gate", "target", "measured", "result"])
    print(f"{result['passed']} pass, {result['failed']} fail, {result['not_measured']} not measured; "
          f"wrote {args.json} and {args.md}")
    if args.compare:
        print()
        compare(json.loads(Path(args.compare).read_text()), result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
