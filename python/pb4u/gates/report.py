"""The gates' run over the selected gates, their table, docs/MODEL_GATES.md and the comparison of two
results (pb4u.gates.measure measures each gate)."""
from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path

from pb4u import defaults
from pb4u.gates.measure import *  # noqa: F401,F403  (the gates, their checks and the measurement)
from pb4u.gates.measure import ROOT

# ---------------------------------------------------------------- the run, the table, the document

def measure_all(args, selected: set[str]) -> dict:
    import pb4u_cpp
    import torch
    torch.set_num_threads(args.threads)
    pb4u_cpp.set_num_threads(args.threads)
    weights_path = Path(args.weights)
    if not weights_path.exists():
        raise SystemExit(f"model_gates: no weight file at {weights_path}")
    started = datetime.now(timezone.utc)
    load = [round(x, 2) for x in os.getloadavg()]
    with tempfile.TemporaryDirectory(prefix="pb4u_gates_") as tmp:
        scratch = Path(tmp)
        weights, how = weight_file(weights_path, scratch)
        if args.refine is None:
            args.refine = pb4u_cpp.load_weights(weights).config.refine
        shown = rel(weights_path) if weights_path.suffix == ".h5" else f"EXPORTED_{weights_path.stem}.h5"
        sim = Sim(Path(args.binary), weights, args.threads, scratch, shown, args.refine)
        inputs = Inputs(Path(args.work), Path(args.train_data), Path(args.eval_data))
        m = Measure(weights, inputs, sim, args)
        gates = []
        for gate in GATES:
            entry = {"name": gate.name, "gate": gate.title, "target": gate.target,
                     "checks": [list(c) for c in gate.checks], "measured": NOT_MEASURED, "pass": None}
            reason = None
            if gate.name not in selected:
                reason = "not selected (--only)"
            elif gate.cost == "slow" and not (args.slow or args.stability_json):
                reason = "slow (the stability suite, about 12 minutes): run with --slow"
            elif gate.cost == "minutes" and args.skip_slow:
                reason = "skipped (--skip-slow)"
            elif gate.cost == "study" and not args.study_json:
                reason = "no study given (--study-json; tools/accuracy_vs_time.py takes about 2 h)"
            elif gate.cost == "results" and not Path(args.results_json).exists():
                reason = f"no results at {args.results_json} (python -m pb4u.evaluate --json)"
            if reason is None:
                t0 = time.time()
                print(f"model_gates: {gate.name} ...", file=sys.stderr, flush=True)
                value = getattr(m, gate.name)()
                if isinstance(value, tuple):       # (NOT_MEASURED, why)
                    value, reason = value
                entry["seconds"] = round(time.time() - t0, 1)
                if value != NOT_MEASURED:
                    entry["measured"] = jsonable(value)
                    entry["pass"] = judge(gate.name, entry["measured"])
            if reason:
                entry["note"] = reason
            entry["commands"] = m.commands.get(gate.name, [])
            entry["value"] = describe(gate.name, entry["measured"])
            gates.append(entry)
            print(f"   {gate.name}: {entry['value']} -> {verdict(entry['pass'])}", file=sys.stderr, flush=True)
        lv0 = inputs._lv0[2] if inputs._lv0 else None
    digest = sha256(weights_path)
    alone = json.loads(Path(args.alone).read_text()) if args.alone else None
    why_not = speed_trade(gates, alone, rel(Path(args.alone)) if alone else "", digest)
    speed = next(g for g in gates if g["name"] == "speed")
    if why_not and speed["pass"] is False:
        speed["note"] = f"no measured trade: {why_not}"
    if speed["pass"] is not None:
        print(f"   speed, with the trade: {speed['value']} -> {verdict(speed['pass'], speed)}", file=sys.stderr, flush=True)
    shown, skip = [], False
    for a in args.argv:      # the notes are the document's words, not part of the measurement
        if skip or a.startswith("--note="):
            skip = False
            continue
        if a == "--note":
            skip = True
            continue
        shown.append(a)
    command = "tools/model_gates.py " + " ".join(shown)
    return {"weights": rel(weights_path), "sha256": digest, "weights_used": how, "refine": args.refine,
            "training": training_of(str(weights_path)) if weights_path.suffix == ".h5" else {},
            "date": started.strftime("%Y-%m-%d %H:%M UTC"), "machine": machine(), "threads": args.threads,
            "command": command, "source": source_version(), "lv0": lv0, "inputs": inputs.used, "built": inputs.built,
            "load_average": load, "notes": args.note, "gates": gates,
            "passed": sum(g["pass"] is True for g in gates), "failed": sum(g["pass"] is False for g in gates),
            "not_measured": sum(g["pass"] is None for g in gates)}


def table(result: dict) -> list[list[str]]:
    return [[g["name"], g["target"], g["value"], verdict(g["pass"], g)] for g in result["gates"]]


def print_table(rows: list[list[str]], header: list[str]) -> None:
    widths = [max(len(str(r[i])) for r in rows + [header]) for i in range(len(header))]
    widths = [min(w, 70) for w in widths]
    for r in [header, ["-" * w for w in widths]] + rows:
        print("  ".join(str(c)[:70].ljust(w) for c, w in zip(r, widths)))


def document(result: dict) -> str:
    mach = result["machine"]
    training = result.get("training") or {}
    trained = (f" ({training['steps']} training iterations, from {training.get('checkpoint', '?')})"
               if "steps" in training else "")
    lines = [
        "# Model gates", "",
        f"Measured {result['date']} on {mach['cpu']}, {mach['cores']} cores ({mach['system']}), "
        f"{result['threads']} thread{'' if result['threads'] == 1 else 's'}, with `{result['command']}` (source {result.get('source', 'unknown')}).", "",
        *([f"Load average at the start: {result['load_average'][0]:g} over the last minute on {mach['cores']} cores "
           "(the speed gate's timings depend on what else runs).", ""] if result.get("load_average") else []),
        f"Weights: `{result['weights']}`{trained}, SHA-256 `{result['sha256']}` ({result['weights_used']}).", "",
        f"Result: **{result['passed']} of {len(result['gates'])} gates pass**, {result['failed']} fail, "
        f"{result['not_measured']} not measured. A gate not measured never counts as a pass. A new default "
        "may ship only when it passes more gates than the one it replaces "
        "(`tools/model_gates.py --json NEW.json --compare OLD.json`).", "",
        "| gate | what | target | measured | result |", "|---|---|---|---|---|"]
    for g in result["gates"]:
        value = g["value"] + (f" ({g['note']})" if g.get("note") and g["pass"] is not True else "")
        lines.append(f"| {g['name']} | {g['gate']} | {g['target']} | {value.replace('|', '/')} | "
                     f"{verdict(g['pass'], g)} |")
    lines += ["", "## How each gate is measured", "",
              "Relative gap = (E − E*)/(E₀ − E*), E the incremental potential of the frame at the network's result "
              f"(pb4u_cpp.Energy, the training's convention: collision weight {defaults.text(defaults.SOLVER_COLLISION_WEIGHT)}, ε = 2 mm), E* its converged Newton "
              "optimum (pb4u_cpp.Newton), E₀ the energy of the inertial prediction x_t + v_t; the code is "
              "`pb4u.gap`, shared with tools/accuracy_vs_time.py. "
              f"lv0: {result.get('lv0') or 'the training t-shirt (not loaded in this run)'}. The already-falling start "
              f"is exact free fall under the simulator's integration after {FALLING_AFTER} frames (x_t and x_{{t−1}} "
              f"dropped by n(n+1)/2·g·dt² for n = {FALLING_AFTER} and {FALLING_AFTER - 1}, a uniform velocity); the "
              f"exact fall of the shirt over {FALL_FRAMES} frames is the same sum, {discrete_fall(FALL_FRAMES):.3f} m "
              "(½ g t² = 4.905 m in continuous time). Stretch is each edge's length over its rest length on the edges "
              "pb4u_sim measures (those at least 1% of the mean edge); \"p99 over the run\" is the largest per-frame "
              "99th percentile. The share inside the body is pb4u_sim's per-frame penetration. Runs have the "
              "divergence guard off except the demo scene's.", ""]
    grouped: dict[tuple, list[str]] = {}
    for g in result["gates"]:
        if g["commands"]:
            grouped.setdefault(tuple(g["commands"]), []).append(g["name"])
    for commands, names in grouped.items():
        lines.append(", ".join(f"`{n}`" for n in names) + ": " + "; ".join(
            f"`{c}`" if c.startswith(("build/", "tools/")) else c for c in commands))
        lines[-1] = "- " + lines[-1]
    missing = [g for g in result["gates"] if g["pass"] is None]
    if missing:
        lines += ["", "## Not measured", ""] + [f"- `{g['name']}`: {g.get('note', '')}" for g in missing]
    demo = next((g for g in result["gates"] if g["name"] == "demo_levels" and g["measured"] != NOT_MEASURED), None)
    if demo:
        lines += ["", "## The demo scene per level", "", "| level | result | p99 stretch | max stretch |",
                  "|---|---|---|---|"]
        for r in demo["measured"]["levels"]:
            lines.append(f"| Lv{r['level']} | " + (stop_reason(r["message"]) if r["stopped_at"] else "200 frames")
                         + f" | {fmt(r['p99'])} | {fmt(r['max'])} |")
    if result.get("notes"):
        lines += ["", "## Notes", ""] + [f"- {n}" for n in result["notes"]]
    if result.get("inputs"):
        lines += ["", "## Inputs (git-ignored, built when missing)", ""] + [
            f"- `{path}`: {how}" for path, how in result["inputs"].items()]
    return "\n".join(lines) + "\n"


def stop_reason(message: str) -> str:
    """pb4u_sim's divergence error in short: "stopped at frame N: what happened"."""
    text = message.split("diverged at ", 1)[-1].split(". Nothing was written")[0]
    return ("stopped at " + text).replace("|", "/")


def compare(old: dict, new: dict) -> int:
    names = [g.name for g in GATES]
    o = {g["name"]: g for g in old["gates"]}
    n = {g["name"]: g for g in new["gates"]}
    rows = []
    for name in names:
        a, b = o.get(name), n.get(name)
        rows.append([name, BY_NAME[name].target,
                     describe(name, a["measured"]) if a else NOT_MEASURED, verdict(a["pass"], a) if a else NOT_MEASURED,
                     describe(name, b["measured"]) if b else NOT_MEASURED, verdict(b["pass"], b) if b else NOT_MEASURED])
    print(f"old: {old['weights']} ({old['sha256'][:12]}, {old['date']})")
    print(f"new: {new['weights']} ({new['sha256'][:12]}, {new['date']})")
    print_table(rows, ["gate", "target", "old", "old result", "new", "new result"])
    po = sum(1 for g in old["gates"] if g["pass"] is True)
    pn = sum(1 for g in new["gates"] if g["pass"] is True)
    unmeasured = [name for name in names if (o.get(name) or {}).get("pass") is None
                  or (n.get(name) or {}).get("pass") is None]
    if unmeasured:
        print(f"not measured in one or both: {', '.join(unmeasured)} (a gate not measured counts as not passed)")
    print(f"old passes {po} of {len(names)} gates, new passes {pn} of {len(names)}: "
          + ("the new weights pass more gates and may replace the old as the default." if pn > po else
             "the new weights do not pass more gates than the old and may not replace them as the default."))
    return 0
