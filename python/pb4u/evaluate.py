"""The paper's table on our data: total loss (HOOD's evaluation convention: one fixed material,
collision weight 1, ε = 1e-3) at Lv1–Lv4 for the full model and the three ablations, on the
project's garments and separately on the MakeHuman garments, averaged over motions and frames; with
the share of penetrating vertices and the largest edge stretch. Writes docs/RESULTS.md.

    python -m pb4u.evaluate --data data/eval.h5 --model full=runs/full/latest.pt \\
        --model no_propagation_control=runs/no_propagation_control/latest.pt ... [--quick] [--json rows.json]

A model is a weight file (.h5) or a training checkpoint (.pt). The C++ engine runs the rollouts
(`--engine cpp`, the default: it is several times faster than torch eager, and long rollouts at Lv4
are affordable); `--engine torch` runs the reference instead. Either way the energies are the torch
terms on the rollout's positions, and the two agree to about 1e-4 (tests/python/test_evaluate.py).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from collections import defaultdict
from datetime import date
from pathlib import Path

import numpy as np
import torch

import pb4u_cpp
from pb4u.catalog import write_atomic
from pb4u.data import Dataset
from pb4u.graph import GarmentGraph
from pb4u.model import VARIANTS
from pb4u.physics import EVALUATION, Material
from pb4u.simulate import GUARD_OFF, SceneState, rollout, rollout_energy
from pb4u.weights import load_weights, model_from_checkpoint, save_weights
from pb4u import defaults

QUICK_GARMENTS = ("tshirt", "skirt", "dress", "makehuman/female_tshirt", "makehuman/male_pants")


def load_model(path: str):
    return load_weights(path)[0] if path.endswith(".h5") else model_from_checkpoint(path)[0]


def weight_file(path: str, folder: Path) -> str:
    """A weight file for the C++ engine: the file itself, or a checkpoint exported into `folder`."""
    if path.endswith(".h5"):
        return path
    model, state = model_from_checkpoint(path)
    out = folder / (Path(path).parent.name + "_" + Path(path).stem + ".h5")
    save_weights(model, out, {"checkpoint": path, "steps": state["step"]})
    return str(out)


def engine_rollout(weights: str, scene: SceneState, frames: int, radius: float, refine: int = 0) -> dict:
    """The same rollout as `rollout` (push-out, then `frames` steps, no divergence guard) run by the
    C++ engine, the network's steps refined by `refine` block descent sweeps (0: the network alone);
    its energies come from the torch terms, by the same code."""
    rest = np.ascontiguousarray(scene.graph.rest.numpy(), np.float32)
    sim = pb4u_cpp.Simulator(weights, rest, np.ascontiguousarray(scene.graph.faces.numpy(), np.int32),
                             refine=refine, **GUARD_OFF)   # refine 0: the network alone, as the torch rollout
    acceleration = tuple(float(a) for a in scene.acceleration)
    body_frames = np.ascontiguousarray(scene.body_frames, np.float32)
    body_faces = np.asarray(scene.body_faces, np.int32)
    run = sim.rollout(rest, frames, dt=scene.dt, acceleration=acceleration, material=scene.material.to_cpp(),
                      friction=scene.friction, body_frames=body_frames, body_faces=body_faces)
    positions = torch.as_tensor(run["positions"])
    return {"positions": positions, "energy": rollout_energy(scene, positions, radius, EVALUATION)}


def garment_set(name: str, attrs: dict) -> str:
    if name.startswith("makehuman/"):
        return "makehuman"
    return "held_out" if attrs.get("held_out") else "project"


def measure(model, data: Dataset, garment: str, motion: str, frames: int, weights: str | None = None,
            refine: int = 0) -> dict:
    """One rollout's row; with `weights`, the C++ engine runs it (the model still gives K), its steps
    refined by `refine` block descent sweeps."""
    v, f, attrs = data.garment(garment)
    graph = GarmentGraph.build(v, f)
    body_frames = data.body_frames(motion)
    body = data.body(data.motion(motion)["body"])
    if frames > len(body_frames):  # loop the motion
        reps = int(np.ceil(frames / len(body_frames)))
        body_frames = np.concatenate([body_frames] * (reps + 1))
    scene = SceneState(graph=graph, body_frames=body_frames, body_faces=body["faces"], dt=1.0 / data.fps,
                       material=Material(), friction=defaults.FRICTION)
    started = time.time()
    if weights:
        out = engine_rollout(weights, scene, frames, model.config.contact_radius, refine)
    else:
        out = rollout(model, scene, frames, losses=EVALUATION, limits=None)  # the table shows divergence as it is
    seconds = time.time() - started
    positions = out["positions"].numpy()
    finite = bool(np.isfinite(positions).all())
    rest = graph.rest.numpy()
    edges = graph.edges.numpy()
    rest_len = np.linalg.norm(rest[edges[:, 1]] - rest[edges[:, 0]], axis=1)
    stretch, penetration = 0.0, []
    query = pb4u_cpp.BodyQuery(np.ascontiguousarray(body_frames[0], np.float32), body["faces"])
    for t in range(1, frames + 1):
        p = positions[t]
        if not np.isfinite(p).all():
            break
        length = np.linalg.norm(p[edges[:, 1]] - p[edges[:, 0]], axis=1)
        stretch = max(stretch, float((length / np.maximum(rest_len, 1e-12)).max()))
        query.update(np.ascontiguousarray(body_frames[t], np.float32))
        penetration.append(pb4u_cpp.find_penetrations(query, np.ascontiguousarray(p, np.float32))["count"] / len(p))
    total = out["energy"]["total"]
    return {"garment": garment, "motion": motion, "level": int(attrs["level"]), "set": garment_set(garment, attrs),
            "triangles": int(len(f)), "K": model.steps_for(graph), "finite": finite,
            "total_loss": float(np.mean(total)) if finite else float("inf"),
            "terms": {k: float(np.mean(v)) for k, v in out["energy"].items()},
            "penetration": float(np.mean(penetration)) if penetration else float("nan"),
            "max_stretch": stretch, "ms_per_frame": 1000.0 * seconds / frames}


def select(data: Dataset, quick: bool, garments: tuple[str, ...] = (), levels: tuple[int, ...] = ()) -> list[tuple[str, str]]:
    pairs = [(g, m) for g, m in data.samples if not garments or g.rsplit("/", 1)[0] in garments]
    if levels:   # a garment's samples are named GARMENT/lvN
        names = {f"lv{n}" for n in levels}
        pairs = [(g, m) for g, m in pairs if g.rsplit("/", 1)[1] in names]
    if not quick:
        return pairs
    chosen, seen = [], set()
    for g, m in pairs:
        base = g.rsplit("/", 1)[0]
        if (base in QUICK_GARMENTS or garments) and (g not in seen):
            chosen.append((g, m))  # the first motion of each garment and level
            seen.add(g)
    return chosen


def summarise(rows: list[dict]) -> list[dict]:
    groups = defaultdict(list)
    for r in rows:
        groups[(r["level"], r["variant"], r["set"])].append(r)
    out = []
    for (level, variant, gset), rs in sorted(groups.items()):
        out.append({"level": level, "variant": variant, "garments": gset,
                    "total_loss": float(np.mean([r["total_loss"] for r in rs])),
                    "penetration": float(np.nanmean([r["penetration"] for r in rs])),
                    "max_stretch": float(np.max([r["max_stretch"] for r in rs])),
                    "nonfinite": int(sum(not r["finite"] for r in rs)), "rollouts": len(rs),
                    "triangles": int(np.mean([r["triangles"] for r in rs])),
                    "K": int(np.round(np.mean([r["K"] for r in rs])))})
    return out


ABLATIONS = tuple(v for v in VARIANTS if v != "full")
RESAMPLES = 10000   # the paired comparison's bootstrap
SET_NAMES = {"project": "project", "held_out": "held-out", "makehuman": "MakeHuman"}   # short, for tables


def paired(rows: list[dict], resamples: int = RESAMPLES, seed: int = 0) -> list[dict]:
    """The full model against each ablation on the same rollouts (garment, motion and level): per
    garment set, level and ablation, the mean of the paired differences of total loss (full − the
    ablation; below zero: full is better), its 95% bootstrap interval (percentiles of `resamples`
    means of the differences drawn with replacement, a fixed seed) and on how many of the rollouts
    full is better. A rollout one of the two did not finish is left out of the pair."""
    by_rollout = defaultdict(dict)
    for r in rows:
        if r.get("finite", True):
            by_rollout[(r["set"], r["level"], r["garment"], r["motion"])][r["variant"]] = r["total_loss"]
    rng = np.random.default_rng(seed)
    out = []
    for gset, level in sorted({(k[0], k[1]) for k in by_rollout}):
        cells = [v for k, v in by_rollout.items() if k[:2] == (gset, level) and "full" in v]
        for ablation in ABLATIONS:
            d = np.array([v["full"] - v[ablation] for v in cells if ablation in v])
            if len(d) == 0:
                continue
            means = d[rng.integers(0, len(d), size=(resamples, len(d)))].mean(axis=1)
            low, high = np.percentile(means, [2.5, 97.5])
            out.append({"garments": gset, "level": level, "ablation": ablation, "rollouts": int(len(d)),
                        "mean_difference": float(d.mean()), "low": float(low), "high": float(high),
                        "full_better": int((d < 0).sum())})
    return out


def paired_lines(comparisons: list[dict]) -> list[str]:
    """The paired comparison as a section of the document, with its verdict per pair."""
    if not comparisons:
        return []
    def verdict(c: dict) -> str:
        if c["high"] < 0:
            return "full better"
        if c["low"] > 0:
            return "full worse"
        return "not distinguished"
    lines = ["## Paired comparison: full against each ablation", "",
             "The same rollouts (garment, motion, level) run by both models: the mean of the differences of "
             "total loss, full − the ablation (below zero: full is better), with its 95% bootstrap interval "
             f"({RESAMPLES:,} resamples of the rollouts, a fixed seed; with three rollouts the interval is a rough "
             "one), and on how many rollouts full is better. Where the interval holds zero, these rollouts do "
             "not tell the two apart.", "",
             "| garments | level | against | rollouts | mean difference (J a frame) | 95% interval | full better on | verdict |",
             "|---|---|---|---|---|---|---|---|"]
    for c in comparisons:
        lines.append(f"| {SET_NAMES.get(c['garments'], c['garments'])} | Lv{c['level']} | {c['ablation']} | {c['rollouts']} | "
                     f"{c['mean_difference']:+.2e} | [{c['low']:+.2e}, {c['high']:+.2e}] | "
                     f"{c['full_better']} of {c['rollouts']} | {verdict(c)} |")
    counts = {v: sum(verdict(c) == v for c in comparisons) for v in ("full better", "full worse", "not distinguished")}
    lines += ["", f"Of {len(comparisons)} pairs: full better on {counts['full better']}, worse on "
              f"{counts['full worse']}, not distinguished on {counts['not distinguished']}.", ""]
    return lines


def write_markdown(path: Path, table: list[dict], meta: dict, comparisons: list[dict] | None = None) -> None:
    order = list(VARIANTS)
    variants = sorted({r["variant"] for r in table}, key=lambda v: order.index(v) if v in order else len(order))
    lines = ["# Results: total loss by resolution level", "",
             f"Measured {meta['date']} on {meta['machine']} with `{meta['command']}`.", "",
             ("Each network step is refined by " + str(meta["refine"]) + " block descent sweeps, as pb4u_sim --refine "
              + str(meta["refine"]) + " runs it. " if meta.get("refine") else "The networks alone (no refinement). ")
             + f"Models: {meta['models']}. All trained at one coarse level only ({meta['training']}); every level "
             "below is unseen in training. Total loss: the sum of the six terms per frame in joules, HOOD's "
             f"evaluation convention (cotton, collision weight 1, ε = 1e-3, friction {defaults.FRICTION:g}), gravity measured "
             "from each frame's start; averaged over frames and rollouts. Penetration: mean share of garment "
             "vertices inside the body; stretch: largest edge length over rest length.", ""]
    for gset in ("project", "held_out", "makehuman"):
        rows = [r for r in table if r["garments"] == gset]
        if not rows:
            continue
        title = {"project": "Project garments (the training types)", "held_out": "Held-out garment types (dress, cardigan)",
                 "makehuman": "MakeHuman garments (third-party, on their own bodies)"}[gset]
        lines += [f"## {title}", "", "| level (triangles, K) | " + " | ".join(variants) + " |",
                  "|---|" + "---|" * len(variants)]
        for level in sorted({r["level"] for r in rows}):
            cells = []
            for v in variants:
                r = next((x for x in rows if x["level"] == level and x["variant"] == v), None)
                cells.append("–" if r is None else f"{r['total_loss']:.3e}" + (" (NaN)" if r["nonfinite"] else ""))
            ref = next(x for x in rows if x["level"] == level)
            lines.append(f"| Lv{level} ({ref['triangles']}) | " + " | ".join(cells) + " |")
        lines += ["", "| level | variant | penetration | max stretch | K | rollouts |", "|---|---|---|---|---|---|"]
        for r in sorted(rows, key=lambda x: (x["level"], variants.index(x["variant"]))):
            lines.append(f"| Lv{r['level']} | {r['variant']} | {100 * r['penetration']:.2f}% | {r['max_stretch']:.3f} | "
                         f"{r['K']} | {r['rollouts']} |")
        lines.append("")
    lines += paired_lines(comparisons or [])
    for note in meta.get("notes", []):   # one paragraph each
        lines += [note, ""]
    write_atomic(path, "\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pb4u.evaluate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", help="evaluation data set (python -m pb4u.data build --kind eval)")
    p.add_argument("--model", action="append", default=[], help="VARIANT=PATH (weights .h5 or checkpoint .pt)")
    p.add_argument("--quick", action="store_true", help="a few garments, one motion each, 20 frames")
    p.add_argument("--frames", type=int, default=0, help="frames per rollout (default: 20 quick, the motion's length)")
    p.add_argument("--garments", default="", help="comma-separated garment names to keep (e.g. tshirt,makehuman/male_pants)")
    p.add_argument("--levels", default="", help="comma-separated resolution levels to keep (e.g. 3,4; default: all)")
    p.add_argument("--json", help="write one row per level, variant and garment set")
    p.add_argument("--out", default="docs/RESULTS.md")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--note", action="append", default=[], help="a paragraph to add at the end of the document")
    p.add_argument("--engine", choices=["cpp", "torch"], default="cpp",
                   help="who runs the rollouts: the C++ engine (default, the fast one) or the torch reference; "
                        "the energies are the torch terms either way")
    p.add_argument("--refine", type=int, default=0,
                   help="block descent sweeps after each network step, as pb4u_sim --refine (C++ engine only; "
                        "default 0: the network alone)")
    p.add_argument("--rows", help="keep each finished rollout's row here (one JSON line each) and skip the "
                                  "rollouts already in it: a long evaluation resumes, or runs as several processes")
    p.add_argument("--from-rows", nargs="+", metavar="FILE",
                   help="instead of running rollouts, write the document (and --json) from the rows that "
                        "--rows kept, of one or more processes")
    p.add_argument("--variants", metavar="LIST",
                   help="with --from-rows: publish only these variants, comma-separated; OLD=NEW publishes the "
                        "rows of OLD under the name NEW (e.g. full_observed=full)")
    args = p.parse_args(argv)
    if args.variants and not args.from_rows:
        p.error("--variants goes with --from-rows")
    if args.from_rows:
        return publish_rows(args, argv)
    if not args.data or not args.model:
        p.error("--data and at least one --model are needed (or --from-rows)")
    if args.refine < 0:
        p.error("--refine must not be negative")
    if args.refine > 0 and args.engine != "cpp":
        p.error("--refine runs on the C++ engine only (the torch reference has no block descent)")
    try:
        levels = tuple(int(n) for n in args.levels.split(",") if n.strip())
    except ValueError:
        p.error("--levels takes comma-separated whole numbers, e.g. 3,4")
    torch.set_num_threads(args.threads)
    pb4u_cpp.set_num_threads(args.threads)
    scratch = tempfile.TemporaryDirectory(prefix="pb4u_evaluate_")
    models = dict(m.split("=", 1) for m in args.model)
    command = "python -m pb4u.evaluate " + " ".join(argv or sys.argv[1:])
    machine = (f"{platform.machine()}, {platform.processor() or 'CPU'}, {args.threads} threads, rollouts on the "
               f"{'C++ engine' if args.engine == 'cpp' else 'torch reference'}")
    kept = read_rows([args.rows]) if args.rows and Path(args.rows).exists() else []
    rows = []
    with Dataset(args.data) as data:
        pairs = select(data, args.quick, tuple(g for g in args.garments.split(",") if g), levels)
        for variant, path in models.items():
            model = weights = None
            for garment, motion in pairs:
                frames = args.frames or (20 if args.quick else int(data.motion(motion)["frames"]) - 1)
                same = {"variant": variant, "model": path, "garment": garment, "motion": motion, "frames": frames,
                        "refine": args.refine, "engine": args.engine}
                done = next((r for r in kept if all(r.get(k) == v for k, v in same.items())), None)
                if done is not None:
                    rows.append(done)
                    continue
                if model is None:
                    model = load_model(path)
                    weights = weight_file(path, Path(scratch.name)) if args.engine == "cpp" else None
                row = measure(model, data, garment, motion, frames, weights, args.refine)
                row.update(same, command=command, machine=machine, date=date.today().isoformat())
                rows.append(row)
                if args.rows:
                    append_row(Path(args.rows), row)
                print(json.dumps({k: row[k] for k in ("variant", "garment", "motion", "total_loss", "penetration",
                                                      "max_stretch", "K", "finite")}), flush=True)
    meta = {"date": date.today().isoformat(), "machine": machine, "notes": args.note, "command": command,
            "models": ", ".join(f"{k} ({v})" for k, v in models.items()), "training": "see docs/TRAINING.md",
            "refine": args.refine}
    return publish(args, rows, meta)


def append_row(path: Path, row: dict) -> None:
    """One rollout's row as a line of its own, after a line that a stopped process left cut short."""
    cut = False
    if path.exists() and path.stat().st_size > 0:
        with open(path, "rb") as kept:   # only its last byte
            kept.seek(-1, os.SEEK_END)
            cut = kept.read(1) != b"\n"
    with open(path, "a") as out:
        out.write(("\n" if cut else "") + json.dumps(row) + "\n")


def read_rows(files) -> list[dict]:
    """The rollout rows that --rows kept (a line cut short by a stopped process is left out)."""
    rows = []
    for name in files:
        for line in Path(name).read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def select_variants(rows: list[dict], spec: str) -> list[dict]:
    """The rows of the variants `spec` names (comma-separated; OLD=NEW renames OLD's rows to NEW, the
    name they had kept as `measured_as`)."""
    names = {}
    for item in (x.strip() for x in spec.split(",") if x.strip()):
        old, _, new = item.partition("=")
        names[old] = new or old
    out = []
    for r in rows:
        if r["variant"] in names:
            renamed = dict(r, variant=names[r["variant"]])
            if renamed["variant"] != r["variant"]:
                renamed["measured_as"] = r["variant"]
            out.append(renamed)
    return out


def publish(args, rows: list[dict], meta: dict) -> int:
    table = summarise(rows)
    if args.json:
        write_atomic(Path(args.json), json.dumps(table, indent=1))
    write_markdown(Path(args.out), table, meta, paired(rows))
    print(json.dumps({"out": args.out, "rows": len(table)}))
    return 0


def publish_rows(args, argv) -> int:
    """--from-rows: the document of rollouts that other processes ran, with their commands."""
    rows = read_rows(args.from_rows)
    if args.variants:
        rows = select_variants(rows, args.variants)
    if not rows:
        print("pb4u.evaluate: the row files hold no finished rollout" + (" of those variants" if args.variants else ""),
              file=sys.stderr)
        return 1
    refines = {r.get("refine", 0) for r in rows}
    if len(refines) > 1:
        print(f"pb4u.evaluate: the rows mix refinement settings ({sorted(refines)}); merge one at a time",
              file=sys.stderr)
        return 1
    commands = list(dict.fromkeys(r.get("command", "?") for r in rows))
    models = dict.fromkeys(f"{r['variant']} ({r.get('model', '?')}"
                           + (f", measured as {r['measured_as']})" if "measured_as" in r else ")") for r in rows)
    meta = {"date": max(r.get("date", "") for r in rows) or date.today().isoformat(),
            "machine": "; ".join(dict.fromkeys(r.get("machine", "?") for r in rows)), "notes": args.note,
            "command": "`, `".join(commands) + "` (" + str(len(rows)) + " rollouts, merged with `python -m "
                       "pb4u.evaluate " + " ".join(argv or sys.argv[1:]),
            "models": ", ".join(models), "training": "see docs/TRAINING.md", "refine": refines.pop()}
    return publish(args, rows, meta)


if __name__ == "__main__":
    sys.exit(main())
