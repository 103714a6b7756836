#!/usr/bin/env python3
"""Does a network's step give block descent a better start than the inertial prediction?
(docs/LOWPASS_PROBE.md)

    .venv/bin/python tools/lowpass_probe.py --model full=runs/recipe3_full/step_7500.pt \\
        --model lowpass=runs/lowpass_full/latest.pt --json docs/lowpass_probe.json

On the frame starts of the accuracy-vs-time study (pb4u.study.measure.reference_frames: the project
and MakeHuman t-shirts under their motions, along a converged Newton trajectory), each start is
priced by its relative gap (E − E*)/(E₀ − E*) (0: the frame's optimum, 1: the inertial prediction),
alone and after 5 and 20 block descent sweeps that start exactly there:

  inertial          x_t + v_t, where pb4u_sim's sweeps start when the network's step loses;
  coast             x_t + v_t + g dt², what an untrained network gives (its residual is zero);
  inertial, projected  the same with every vertex within the collision's ε of the body moved out
                    to ε along its normal (what the contact term alone costs a start);
  optimum, lowpass  x₀ + S_ℓ(x* − x₀), the long-range part of the optimum's own displacement
                    (pb4u.lowpass): what a network that knew the long-range part alone would give;
  teacher, lowpass  the same of 3 Newton iterations, the training's teacher (teacher k: of k, with
                    --teacher-iterations);
  NAME              the network's step (torch, its features as trained);
  NAME, lowpass     x₀ + S_ℓ(x_net − x₀);
  NAME, search      whichever of the inertial prediction and NAME, lowpass has the lower potential,
                    as pb4u_sim's start search picks, with the share of frames it picks the network's;
  NAME, by sweeps   whichever of the inertial prediction and NAME has the lower potential after 5
                    sweeps from each (a start search that pays 5 sweeps a candidate to judge starts
                    by what the sweeps make of them, not by their potential, which is mostly contact).

A network earns its place in the refined loop where its rows after the sweeps are below the
inertial row's; the optimum row says how far that can go.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))

SWEEPS = (0, 5, 20)


def network_step(model, graph, frame, dt: float) -> np.ndarray:
    """The network's result on the frame (torch; the features and scaling as trained)."""
    from pb4u.model import integrate
    from pb4u.study.probe_cli import network_update
    x, prev, update = network_update(model, graph, frame, dt)
    return integrate(x, prev, update).numpy()


def takes_network(inertial: list[float], network: list[float], after: int) -> bool:
    """A start search's choice between two starts priced by `priced` (their gaps after SWEEPS): the
    network's when its gap after `after` sweeps (0: the start itself) is below the inertial one's."""
    column = SWEEPS.index(after)
    return network[column] < inertial[column]


def projected(frame, x: np.ndarray) -> np.ndarray:
    """x with every vertex nearer the body at t+1 than the collision's ε (or inside it) moved out
    along the body's normal to ε: the start without the contact term's excess."""
    from pb4u.gap import RADIUS, TRAINING
    x = np.array(x, np.float64)
    if frame.query_next is None:
        return x
    c = frame.query_next.closest(np.ascontiguousarray(x, np.float32), RADIUS)
    eps = TRAINING["collision_epsilon"]
    depth = np.einsum("ij,ij->i", x - c["point"], c["normal"])
    near = (c["face"] >= 0) & (depth < eps)
    x[near] += (eps - depth[near])[:, None] * c["normal"][near]
    return x


def probe(args) -> list[dict]:
    import pb4u_cpp
    from pb4u.gap import FRICTION, GRAVITY, RADIUS, TRAINING, energy, newton_step, relative_gap
    from pb4u.graph import GarmentGraph
    from pb4u.lowpass import LowPass
    from pb4u.study import probe_cli
    models, data, dt = probe_cli.load(args)
    teachers = [int(k) for k in args.teacher_iterations.split(",")]
    rows = []
    started = time.time()
    for set_name, level, v, f, newton, kept in probe_cli.scenes(args, data):
        rest, faces = np.ascontiguousarray(v, np.float32), np.ascontiguousarray(f, np.int32)
        graph = GarmentGraph.build(v, f)
        emodel = pb4u_cpp.Energy(rest, faces)
        solver = pb4u_cpp.BlockDescent(rest, faces)
        lowpass = LowPass(graph, args.length)
        gaps: dict[str, list[list[float]]] = {}
        picks: dict[str, list[bool]] = {}
        errors: dict[str, list[tuple[float, float]]] = {}
        for frame, x_star, _, _ in kept:
            e_star = energy(emodel, frame, x_star, dt, TRAINING)
            x0 = (frame.x_t + frame.v_t).astype(np.float64)
            e_zero = energy(emodel, frame, x0, dt, TRAINING)

            def priced(x):
                x = np.ascontiguousarray(x, np.float32)
                out = []
                for n in SWEEPS:
                    y = x
                    if n > 0:
                        y, _ = solver.step(frame.x_t, frame.v_t, x0=x, dt=dt, acceleration=GRAVITY, friction=FRICTION,
                                           body_next=frame.query_next, contact_t=frame.contact_t, iterations=n,
                                           contact_radius=RADIUS, start_search=False, **TRAINING)
                    out.append(relative_gap(energy(emodel, frame, np.asarray(y), dt, TRAINING), e_star, e_zero))
                return out

            def low(x):
                return x0 + lowpass.apply(np.asarray(x, np.float64) - x0)

            starts = {"inertial": x0, "coast": x0 + np.asarray(GRAVITY, np.float64) * dt * dt,
                      "inertial, projected": projected(frame, x0), "optimum, lowpass": low(x_star)}
            for k in teachers:
                teacher = np.asarray(newton_step(newton, frame, dt, k)[0])
                starts["teacher, lowpass" if k == 3 else f"teacher {k}, lowpass"] = low(teacher)
            for name, model in models.items():
                x_net = network_step(model, graph, frame, dt)
                starts[name] = x_net
                starts[name + ", lowpass"] = low(x_net)
            # the long-range error itself, the training's criterion: ‖S_ℓ(x − x*)‖²_M of each start (M the
            # vertex areas; one material), over the inertial prediction's
            area = lowpass.area[:, None]

            def long_range(x):
                return float((area * lowpass.apply(np.asarray(x, np.float64) - x_star) ** 2).sum() / area.sum())
            reference = long_range(x0)
            for name, x in starts.items():
                gaps.setdefault(name, []).append(priced(x))
                error = long_range(x)
                errors.setdefault(name, []).append((error / max(reference, 1e-300), np.sqrt(error) * 1e3))
            for name in models:   # the start searches between the inertial prediction and the network
                for search, start, after in ((", search", ", lowpass", 0), (", by sweeps", "", 5)):
                    net = gaps[name + start][-1]
                    took = takes_network(gaps["inertial"][-1], net, after)
                    picks.setdefault(name + search, []).append(took)
                    gaps.setdefault(name + search, []).append(net if took else gaps["inertial"][-1])
                    errors.setdefault(name + search, []).append(errors[name + start][-1] if took
                                                                else errors["inertial"][-1])
        for name, g in gaps.items():
            g = np.asarray(g)
            row = {"set": set_name, "level": level, "vertices": int(len(v)), "start": name, "frames": len(g),
                   **{f"gap_{n}": float(np.mean(g[:, j])) for j, n in enumerate(SWEEPS)},
                   "long_range": float(np.mean([e[0] for e in errors[name]])),
                   "long_range_mm": float(np.mean([e[1] for e in errors[name]]))}
            if name in picks:
                row["network_share"] = float(np.mean(picks[name]))
            rows.append(row)
            print(f"lowpass_probe: {set_name} Lv{level} {name:<24} " +
                  "  ".join(f"+{n} {row[f'gap_{n}']:.3g}" for n in SWEEPS) +
                  f"  long-range {row['long_range']:.3g} ({row['long_range_mm']:.3g} mm)" +
                  (f"  network start on {row['network_share']:.0%}" if "network_share" in row else ""), flush=True)
        print(f"lowpass_probe: {set_name} Lv{level}: {len(kept)} frame starts, {time.time() - started:.0f} s", flush=True)
        started = time.time()
    data.close()
    return rows


def write_markdown(meta: dict, path: Path) -> None:
    from pb4u.catalog import write_atomic
    rows = meta["rows"]
    lines = ["# Starts for block descent: the inertial prediction, a network's step, their long-range parts", "",
             f"Measured {meta['date']} on {meta['machine']} with `{meta['command']}`; {meta['frames']} frame starts "
             f"per level after {meta['warmup']} warm-up frames on a converged Newton trajectory (the accuracy-vs-time "
             "study's starts). Relative gap (E − E*)/(E₀ − E*), mean over the starts: 0 is the frame's optimum, 1 the "
             "inertial prediction. Each start alone, then after 5 and 20 block descent sweeps started exactly there. "
             f"*lowpass*: x₀ + S_ℓ(x − x₀) with ℓ = {meta['length']} m (pb4u.lowpass), x₀ the inertial prediction; "
             "*projected*: every vertex within the collision's ε of the body moved out to ε along its normal; "
             "*optimum* is the frame's converged Newton result, *teacher* 3 Newton iterations (the training's target); "
             "*search*: the lower potential of the inertial prediction and the network's low-passed step, with the "
             "share of frames that take the network's"
             + ("; *by sweeps*: the lower potential after 5 sweeps from the inertial prediction and from the "
                "network's step (its +20 column: the 20 sweeps from the one it takes)"
                if any(r["start"].endswith(", by sweeps") for r in rows) else "") + ".", ""]
    measured = all("long_range" in r for r in rows)
    if measured:
        lines += ["*Long-range error*: ‖S_ℓ(x − x*)‖²_M of the start against the frame's optimum x* (M the vertex "
                  "areas), over the inertial prediction's, mean over the starts (the training's criterion, "
                  "`--lowpass-length`), and its RMS in mm.", ""]
    lines += ["| set | level | start | alone | +5 sweeps | +20 sweeps | network start |"
              + (" long-range error | RMS mm |" if measured else ""),
              "|---|---|---|---|---|---|---|" + ("---|---|" if measured else "")]
    for r in rows:
        share = f"{r['network_share']:.0%}" if "network_share" in r else ""
        lines.append(f"| {r['set']} | Lv{r['level']} | {r['start']} | {r['gap_0']:.3g} | {r['gap_5']:.3g} | "
                     f"{r['gap_20']:.3g} | {share} |"
                     + (f" {r['long_range']:.3g} | {r['long_range_mm']:.3g} |" if measured else ""))
    lines.append("")
    if meta.get("models"):
        lines += ["Models: " + ", ".join(f"{k} = `{v}`" for k, v in meta["models"].items()) + ".", ""]
    if meta.get("note"):
        lines += ["## Reading", "", meta["note"], ""]
    write_atomic(path, "\n".join(lines))


def main(argv=None) -> int:
    from pb4u.study import probe_cli
    p = probe_cli.arguments(__doc__, "LOWPASS_PROBE.md", "1")
    p.add_argument("--length", type=float, default=0.05, help="the low-pass length ℓ, m")
    p.add_argument("--teacher-iterations", default="3",
                   help="Newton iterations of the teacher rows, comma-separated (3: the training's teacher)")
    args = p.parse_args(argv)
    if not args.render and not args.length > 0:
        p.error("--length must be positive")
    return probe_cli.run(p, args, argv, "lowpass_probe", probe, write_markdown,
                         {"length": args.length, "models": dict(spec.split("=", 1) for spec in args.model)})


if __name__ == "__main__":
    sys.exit(main())
