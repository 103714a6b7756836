#!/usr/bin/env python3
"""How the update scaling changes trained networks' single frames (docs/SCALING_PROBE.md).

    .venv/bin/python tools/scaling_probe.py --model full=runs/recipe3_full/step_7500.pt \\
        --model no_update_scaling=runs/recipe3_no_update_scaling/step_7500.pt --json docs/scaling_probe.json

Each trained network (torch, a checkpoint or weight file) runs on the frame starts of the
accuracy-vs-time study (pb4u.study.measure.reference_frames: the project and MakeHuman t-shirts
under their motions, along a converged Newton trajectory) with its features exactly as trained, and
its decoded residual r turned into the update in four ways:

  as trained  the model's own scaling;
  vertex      r · S_i, S_i = L_i / L_base;
  off         r, unscaled (with log S_i still among the features: the "observed" scaling);
  centred     r̄ + S_i (r − r̄), r̄ the mass-weighted mean of r over the garment piece: the motion of
              the piece as a whole kept, only the deviation from it scaled.

Each result is priced by the relative gap (E − E*)/(E₀ − E*) of the frame's incremental potential
(0: the optimum, 1: no better than coasting), alone and followed by `--sweeps` block descent sweeps
started as pb4u_sim --refine starts them (the lower of the network's step and the inertial
prediction). Nothing is retrained: this measures what the trained weights do under each output.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))

OUTPUTS = ("as trained", "vertex", "off", "centred")


def network_step(model, graph, frame, dt: float) -> dict[str, np.ndarray]:
    """The frame's result under each way of turning the decoded residual into the update."""
    from pb4u.gap import GRAVITY
    from pb4u.model import integrate, piece_mean
    from pb4u.study.probe_cli import network_update
    trace: dict = {}
    x, prev, update = network_update(model, graph, frame, dt, trace)
    acceleration = torch.tensor(GRAVITY)
    r = trace["decoded"] * model.config.output_scale
    s = (graph.vertex_edge_length / model.config.l_base)[:, None].to(r.dtype)
    external = (acceleration * (dt * dt))[None, :].to(r.dtype)
    mean = piece_mean(r, graph)
    updates = {"as trained": update, "vertex": external + s * r, "off": external + r,
               "centred": external + mean + s * (r - mean)}
    return {name: integrate(x, prev, u).numpy() for name, u in updates.items()}


def refine(sweeps, frame, dt: float, x: np.ndarray) -> np.ndarray:
    """The sweeps of `sweeps` (a pb4u.gap.BlockDescentMethod) after the network's step x, started as
    pb4u_sim --refine starts them (the start search: the lower potential of x and the inertial prediction)."""
    return sweeps.step(frame, dt, guess=(x, 0.0))[0]


def probe(args) -> list[dict]:
    import pb4u_cpp
    from pb4u.gap import TRAINING, BlockDescentMethod, energy, relative_gap
    from pb4u.graph import GarmentGraph
    from pb4u.study import probe_cli
    models, data, dt = probe_cli.load(args)
    for name, model in models.items():
        if model.config.parametrisation != 2:
            raise SystemExit(f"scaling_probe: {name} is not of parametrisation 2 (no residual to scale)")
    rows = []
    started = time.time()
    for set_name, level, v, f, _, kept in probe_cli.scenes(args, data):
        graph = GarmentGraph.build(v, f)
        emodel = pb4u_cpp.Energy(v, f)
        sweeps = BlockDescentMethod("sweeps", v, f, args.sweeps)
        gaps: dict[tuple[str, str, bool], list[float]] = {}
        for frame, x_star, _, _ in kept:
            e_star = energy(emodel, frame, x_star, dt, TRAINING)
            e_zero = energy(emodel, frame, frame.x_t + frame.v_t, dt, TRAINING)
            for name, model in models.items():
                for output, x in network_step(model, graph, frame, dt).items():
                    x = np.ascontiguousarray(x, np.float32)
                    refined = refine(sweeps, frame, dt, x)
                    for with_sweeps, result in ((False, x), (True, refined)):
                        e = energy(emodel, frame, result, dt, TRAINING)
                        gaps.setdefault((name, output, with_sweeps), []).append(relative_gap(e, e_star, e_zero))
        for (name, output, with_sweeps), g in gaps.items():
            rows.append({"set": set_name, "level": level, "vertices": int(len(v)), "model": name,
                         "output": output, "sweeps": args.sweeps if with_sweeps else 0,
                         "relative_gap": float(np.mean(g)), "frames": len(g)})
        print(f"scaling_probe: {set_name} Lv{level}: {len(kept)} frame starts, {time.time() - started:.0f} s",
              flush=True)
        for row in rows[-len(gaps):]:
            print(f"   {row['model']:<20} {row['output']:<11} sweeps {row['sweeps']:3d}  gap {row['relative_gap']:.3g}",
                  flush=True)
        started = time.time()
    data.close()
    return rows


def write_markdown(meta: dict, path: Path) -> None:
    rows = meta["rows"]
    levels = sorted({r["level"] for r in rows})
    lines = ["# Update scaling of trained networks, frame by frame", "",
             f"Measured {meta['date']} on {meta['machine']} with `{meta['command']}`; {meta['frames']} frame "
             f"starts per level after {meta['warmup']} warm-up frames, on a converged Newton trajectory "
             "(the accuracy-vs-time study's starts). Relative gap (E − E*)/(E₀ − E*), mean over the starts: 0 "
             "is the frame's optimum, 1 no better than coasting. The features are always as trained "
             "(log S_i among them); only the decoded residual r becomes the update differently: *vertex* "
             "r·S_i, *off* r (the `observed` scaling of the engine), *centred* r̄ + S_i(r − r̄) with r̄ the "
             "residual's mass-weighted mean over the garment piece.", ""]
    for sweeps in sorted({r["sweeps"] for r in rows}):
        title = "the network alone" if sweeps == 0 else f"the network followed by {sweeps} block descent sweeps"
        lines += [f"## {title}", "", "| set | model | output | " + " | ".join(f"Lv{l}" for l in levels) + " |",
                  "|---|---|---|" + "---|" * len(levels)]
        keys = []
        for r in rows:
            k = (r["set"], r["model"], r["output"])
            if r["sweeps"] == sweeps and k not in keys:
                keys.append(k)
        for k in keys:
            cells = []
            for level in levels:
                hit = [r for r in rows if (r["set"], r["model"], r["output"]) == k and r["level"] == level
                       and r["sweeps"] == sweeps]
                cells.append(f"{hit[0]['relative_gap']:.3g}" if hit else "–")
            lines.append(f"| {k[0]} | {k[1]} | {k[2]} | " + " | ".join(cells) + " |")
        lines.append("")
    if meta.get("note"):
        lines += ["## Reading", "", meta["note"], ""]
    from pb4u.catalog import write_atomic
    write_atomic(path, "\n".join(lines))


def main(argv=None) -> int:
    from pb4u.study import probe_cli
    p = probe_cli.arguments(__doc__, "SCALING_PROBE.md", "1,2,3,4")
    p.add_argument("--sweeps", type=int, default=20)
    args = p.parse_args(argv)
    return probe_cli.run(p, args, argv, "scaling_probe", probe, write_markdown)


if __name__ == "__main__":
    sys.exit(main())
