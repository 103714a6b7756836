"""What accuracy costs in time (the study behind docs/ACCURACY_VS_TIME.md): every method on the same
frame starts, priced by the same incremental potential against each frame's converged optimum.
pb4u.study.measure runs the methods, pb4u.study.report writes the document; the command line is
tools/accuracy_vs_time.py (or python -m pb4u.study).

    .venv/bin/python tools/accuracy_vs_time.py [--quick] [--json FILE] [--data data/eval.h5]
    .venv/bin/python tools/accuracy_vs_time.py --convergence 200    # Newton on 200 frames at Lv4
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pb4u.study.measure import *  # noqa: F401,F403
from pb4u.study.measure import ROOT, SETS, convergence, probe, selection, study
from pb4u.study.report import *  # noqa: F401,F403
from pb4u.study.measure import write_json
from pb4u.study.report import publish

def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=str(ROOT / "data" / "eval.h5"))
    p.add_argument("--quick", action="store_true", help="Lv1 and Lv2, 2 frame starts: a few minutes")
    p.add_argument("--json", help="also write one row per level and method here")
    p.add_argument("--levels", default="1,2,3,4", help="levels to study, comma-separated (default all four)")
    p.add_argument("--sets", default=",".join(SETS), help=f"garment sets to study, comma-separated ({', '.join(SETS)})")
    p.add_argument("--warmup", type=int, default=4, help="Newton frames simulated before the first frame start")
    p.add_argument("--frames", type=int, default=4, help="frame starts per level")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-peer", action="store_true", help="leave out the peer simulator")
    p.add_argument("--resume", action="store_true",
                   help="go on from the levels an interrupted run with the same settings finished")
    p.add_argument("--partial", default=str(ROOT / "runs" / "accuracy_vs_time" / "partial.json"),
                   help="where the finished levels are kept while the study runs")
    p.add_argument("--convergence", type=int, default=0, metavar="FRAMES",
                   help="instead: Newton on FRAMES frames at Lv4, writing docs/newton_convergence.json")
    p.add_argument("--probe", nargs=2, metavar=("SET", "LEVEL"),
                   help="instead: the default GNN's vertices inside the body and energy terms on one frame start")
    p.add_argument("--render", action="store_true", help="only rebuild the document and the plot from the JSON")
    p.add_argument("--readme-table", action="store_true", help="print the README's table of methods from the JSON")
    p.add_argument("--from-partial", metavar="WHY",
                   help="write the JSON, plot and document from an interrupted study's saved levels (--partial), "
                        "stating WHY the others are missing")
    p.add_argument("--docs", default=str(ROOT / "docs"))
    args = p.parse_args(argv)
    if args.readme_table:
        print(methods_table(json.loads((Path(args.docs) / "accuracy_vs_time.json").read_text())["rows"]))
        return 0
    if not Path(args.data).exists() and not args.render:
        print(f"accuracy_vs_time: no eval data at {args.data}; build it with "
              "`python -m pb4u.data build --kind eval --out data/eval.h5`", file=sys.stderr)
        return 1
    pb4u_cpp.set_num_threads(args.threads)
    docs = Path(args.docs)
    meta = {"date": date.today().isoformat(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "threads": args.threads, "command": "tools/accuracy_vs_time.py " + " ".join(argv or sys.argv[1:])}
    conv_path, study_path = docs / "newton_convergence.json", docs / "accuracy_vs_time.json"
    if args.probe:
        probe(args)
        return 0
    if args.render:
        result = json.loads(study_path.read_text())
        plot(result["rows"], docs / "accuracy_vs_time.png")
        conv = json.loads(conv_path.read_text()) if conv_path.exists() else partial_convergence()
    elif args.from_partial:
        saved = json.loads(Path(args.partial).read_text())
        key = saved["key"]
        if key["peer"]:
            load_peers()   # the peer's description
        done = [tuple(d) for d in saved["done"]]
        meta["weights"] = default_weights_note(meta["date"])
        meta["command"] = (f"tools/accuracy_vs_time.py --threads {key['threads']} --json docs/accuracy_vs_time_rows.json, "
                           f"stopped after {', '.join(f'{s} Lv{lv}' for s, lv in done)} and written with --from-partial")
        result = {"rows": saved["rows"], "checks": saved["checks"], "warmup": key["warmup"], "frames": key["frames"],
                  "levels": key["levels"], "peer": peer_note() if key["peer"] else None,
                  "missing": [[s, lv] for s in SETS for lv in key["levels"] if (s, lv) not in done],
                  "missing_reason": args.from_partial, "meta": meta}
        conv = publish(result, args, study_path, conv_path, docs)
    elif args.convergence:
        conv = convergence(args) | meta
        write_json(conv, conv_path)
        result = json.loads(study_path.read_text()) if study_path.exists() else None
    else:
        meta["weights"] = default_weights_note(meta["date"])
        result = study(args) | {"meta": meta}
        sets, levels = selection(args)
        left_out = [[s, lv] for s in SETS for lv in (1, 2, 3, 4) if s not in sets or lv not in levels]
        if left_out and not args.quick:
            result |= {"missing": left_out, "missing_reason": "not run: this study was limited to "
                       f"--sets {','.join(sets)} --levels {','.join(map(str, levels))}."}
        Path(args.partial).unlink(missing_ok=True)
        conv = publish(result, args, study_path, conv_path, docs)
    write_document(result or {}, conv, (result or {}).get("meta", meta), docs / "ACCURACY_VS_TIME.md")
    print(f"accuracy_vs_time: wrote {docs / 'ACCURACY_VS_TIME.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
