"""The command line that the probes on the study's frame starts share (tools/scaling_probe.py,
tools/lowpass_probe.py): models by NAME=PATH, the sets, levels and starts, and a document written
from rows that --json keeps, so that --render writes it again (with --note, a new reading)."""
from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path
from typing import Callable

from pb4u.study.measure import ROOT


def arguments(description: str, document: str, levels: str) -> argparse.ArgumentParser:
    """The shared options; `document` is the default --out under docs/, `levels` the default levels."""
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", action="append", default=[], help="NAME=PATH (checkpoint .pt or weights .h5)")
    p.add_argument("--data", default=str(ROOT / "data" / "eval.h5"))
    p.add_argument("--sets", default="project,makehuman")
    p.add_argument("--levels", default=levels)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--frames", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", help="the rows and settings (written; with --render, read)")
    p.add_argument("--out", default=str(ROOT / "docs" / document))
    p.add_argument("--note", help="a paragraph for the document's reading")
    p.add_argument("--render", action="store_true", help="only rewrite --out from --json")
    return p


def run(p: argparse.ArgumentParser, args, argv, tool: str, probe: Callable[[argparse.Namespace], list[dict]],
        write_markdown: Callable[[dict, Path], None], settings: dict | None = None) -> int:
    """--render, or the probe's rows with the run's date, machine and command (and `settings`) into
    --json and the document."""
    from pb4u.catalog import write_atomic
    if args.render:
        if not args.json:
            p.error("--render needs --json")
        meta = json.loads(Path(args.json).read_text())
        if args.note:
            meta["note"] = args.note
            write_atomic(Path(args.json), json.dumps(meta, indent=1))
        write_markdown(meta, Path(args.out))
        print(f"wrote {args.out}")
        return 0
    if not args.model:
        p.error("at least one --model NAME=PATH is needed")
    from pb4u.machine import describe
    rows = probe(args)
    meta = {"date": datetime.date.today().isoformat(), "machine": describe(),
            "command": f"tools/{tool}.py " + " ".join(argv if argv is not None else sys.argv[1:]),
            "warmup": args.warmup, "frames": args.frames, **(settings or {}), "rows": rows, "note": args.note or ""}
    if args.json:
        write_atomic(Path(args.json), json.dumps(meta, indent=1))
    write_markdown(meta, Path(args.out))
    print(f"wrote {args.out}")
    return 0


def load(args) -> tuple[dict, "object", float]:
    """The run's threads set, its models by NAME (torch, from checkpoints or weight files), the
    evaluation data and its frame time: (models, data, dt)."""
    import pb4u_cpp
    import torch
    from pb4u.data import Dataset
    from pb4u.evaluate import load_model
    torch.set_num_threads(args.threads)
    pb4u_cpp.set_num_threads(args.threads)
    models = {}
    for spec in args.model:
        name, path = spec.split("=", 1)
        models[name] = load_model(path).eval()
    data = Dataset(args.data)
    return models, data, 1.0 / data.fps


def scenes(args, data):
    """Each set and level of the run: (set, level, rest, faces, newton, kept), `kept` the frame
    starts on the converged Newton trajectory (pb4u.study.measure.reference_frames)."""
    from pb4u.study.measure import SETS, reference_frames
    for set_name in args.sets.split(","):
        garment, motion = SETS[set_name]
        for level in (int(x) for x in args.levels.split(",")):
            v, f, newton, kept = reference_frames(data, garment, motion, level, args.warmup, args.frames)
            yield set_name, level, v, f, newton, kept


def network_update(model, graph, frame, dt: float, trace: dict | None = None):
    """The torch model's update on a frame start (pb4u.gap.Frame; its features as trained, cotton,
    the study's friction and contact radius): (x_t, x_{t−1}, update) as tensors; `trace` gets the
    model's intermediate values."""
    import torch
    from pb4u.features import WorldEdges
    from pb4u.gap import FRICTION, GRAVITY, RADIUS
    from pb4u.physics import Material
    from pb4u.simulate import world_edges
    x = torch.as_tensor(frame.x_t)
    prev = torch.as_tensor(frame.x_prev)
    if frame.query_now is None:   # free space
        world = WorldEdges.empty(x.dtype)
    else:
        world, _ = world_edges(frame.query_now, frame.query_faces, frame.body_now, frame.body_next, x, RADIUS)
    with torch.no_grad():
        update = model(graph, x, prev, dt, torch.tensor(GRAVITY), Material(), FRICTION,
                       torch.zeros(graph.num_vertices, dtype=torch.bool), world, trace=trace)
    return x, prev, update
