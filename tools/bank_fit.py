#!/usr/bin/env python3
"""Can the network fit a fixed bank of one moving scene's frames? (docs/TRAINING.md, recipe 4)

    .venv/bin/python tools/bank_fit.py --scene tshirt/lv0:mannequin_arm_raise_0 --frames 40 \\
        --iterations 2000 --lr 1e-3 --json runs/bank_fit/plain.json

The scene's garment starts at rest on its body and follows its teacher (TrainConfig.teacher_iterations
projected Newton iterations a frame); after --skip frames, --frames frames' states and teacher results
are kept. A fresh model (its normalisers set on the bank) is then fitted to those frames only, by Adam,
one frame at a time, on the low-pass teacher loss's position term (pb4u.lowpass, ℓ = --length)
over the same term of the inertial prediction x_t + v_t: no noise, no clipping, no state that the
model made. Every tenth of the run the whole bank is priced: the median over the frames of
position / inertial, and the ratio of their means. A model that can represent the frames' long-range
corrections ends well below 1 on its own training frames; one that has learnt only what x_t + v_t
already has (to hold the garment up) stays at 1.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))


def make_bank(data: Path, scene: str, frames: int, teacher_iterations: int, radius: float, skip: int = 0):
    """The scene's sequence and `frames` (x_t, x_prev, world edges, teacher target, dt) along its
    teacher trajectory from rest, after its first `skip` frames."""
    from pb4u.simulate import world_edges
    from pb4u.train import Teacher, TrainConfig, load_sequences
    config = TrainConfig(teacher_iterations=teacher_iterations)
    sequences, dataset = load_sequences(data, False, scene)
    seq = sequences[0]
    seq.reset(np.random.default_rng(0), config)
    teacher = Teacher(config)
    bank = []
    for t in range(skip + frames):
        body_now, body_next, dt = seq.bodies()
        seq.now.update(body_now)
        seq.next.update(body_next)
        world, contact_t = world_edges(seq.now, seq.faces, body_now, body_next, seq.x, radius)
        target, _ = teacher.target(seq, dt, contact_t)
        if t >= skip:
            bank.append((seq.x.clone(), seq.prev.clone(), world, target.clone(), dt))
        seq.prev, seq.x = seq.x, target
        seq.frame += 1
    dataset.close()
    return seq, bank, teacher.seconds / max(teacher.calls, 1)


def fit(args) -> dict:
    import torch

    from pb4u.lowpass import LowPass
    from pb4u.model import ModelConfig, Pb4uModel, integrate, variant_config
    from pb4u.train import position_term
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    config = ModelConfig(latent=args.latent, force_feature=args.force_feature, spread_length=args.spread_length)
    config = variant_config(config, args.variant)
    if args.mgn_layers is not None:
        config = dataclasses.replace(config, mgn_layers=args.mgn_layers)
    if args.k_base is not None:
        config = dataclasses.replace(config, k_base=args.k_base)
    seq, bank, teacher_s = make_bank(Path(args.data), args.scene, args.frames, args.teacher_iterations,
                                     config.contact_radius, args.skip)
    model = Pb4uModel(dataclasses.replace(config, l_base=seq.graph.mean_edge_length))
    lowpass = LowPass(seq.graph, args.length)

    # --inertial-base: the scene's external acceleration is withheld, so that a zero output is x_t + v_t
    acceleration = torch.zeros(3) if args.inertial_base else seq.acceleration

    def run(x, prev, world, dt):
        return model(seq.graph, x, prev, dt, acceleration, seq.material, seq.friction, seq.pinned, world)

    def term(x, prev, update, target):
        """The low-pass position term of the step x_t + v_t + update against the teacher's target."""
        return position_term(integrate(x, prev, update), target, seq.graph, seq.material, lowpass)

    references = [float(term(x, prev, torch.zeros_like(x), target)) for x, prev, _, target, _ in bank]
    model.set_accumulating(True)
    with torch.no_grad():
        for x, prev, world, _, dt in bank:
            run(x, prev, world, dt)
    model.set_accumulating(False)

    def price() -> dict:
        terms = []
        with torch.no_grad():
            for x, prev, world, target, dt in bank:
                terms.append(float(term(x, prev, run(x, prev, world, dt), target)))
        terms = np.asarray(terms)
        return {"median_ratio": float(np.median(terms / np.maximum(references, 1e-12))),
                "ratio_of_means": float(terms.mean() / max(np.mean(references), 1e-12))}

    optimizer = torch.optim.Adam(model.parameters(), lr=args.lr)
    rng = np.random.default_rng(args.seed)
    rows = [{"iteration": 0, **price()}]
    print(f"bank_fit: {len(bank)} frames of {args.scene} (teacher {1000 * teacher_s:.0f} ms a frame), inertial "
          f"term mean {np.mean(references):.3g}; untrained: median {rows[0]['median_ratio']:.3g}", flush=True)
    started = time.time()
    every = max(1, args.iterations // 10)
    for it in range(1, args.iterations + 1):
        k = int(rng.integers(len(bank)))
        x, prev, world, target, dt = bank[k]
        optimizer.zero_grad()
        loss = term(x, prev, run(x, prev, world, dt), target) / (references[k] + args.floor)
        loss.backward()
        optimizer.step()
        if it % every == 0 or it == args.iterations:
            rows.append({"iteration": it, "seconds": round(time.time() - started, 1), **price()})
            print(f"bank_fit: iteration {it}: median position / inertial {rows[-1]['median_ratio']:.3g}, ratio of "
                  f"means {rows[-1]['ratio_of_means']:.3g}", flush=True)
    return {"scene": args.scene, "frames": len(bank), "skip": args.skip, "teacher_iterations": args.teacher_iterations,
            "inertial_mean": float(np.mean(references)), "model_config": json.loads(model.config.to_json()),
            "inertial_base": args.inertial_base, "lr": args.lr, "iterations": args.iterations, "length": args.length, "rows": rows,
            "best_median_ratio": min(r["median_ratio"] for r in rows[1:]) if len(rows) > 1 else None}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=str(ROOT / "data" / "train.h5"))
    p.add_argument("--scene", default="tshirt/lv0:mannequin_arm_raise_0", help="GARMENT:MOTION of the data")
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--skip", type=int, default=0, help="teacher frames run before the bank's first")
    p.add_argument("--teacher-iterations", type=int, default=3)
    p.add_argument("--iterations", type=int, default=2000)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--floor", type=float, default=0.01, help="added to each frame's inertial term in the loss")
    p.add_argument("--length", type=float, default=0.05, help="the low-pass length ℓ, m")
    p.add_argument("--latent", type=int, default=32)
    p.add_argument("--variant", default="full", choices=["full", "no_propagation_control", "no_update_scaling", "mgn"])
    p.add_argument("--mgn-layers", type=int, default=None)
    p.add_argument("--k-base", type=int, default=None, help="propagation steps at the training level (default 15)")
    p.add_argument("--force-feature", action="store_true")
    p.add_argument("--inertial-base", action="store_true",
                   help="withhold gravity from the model, so that its zero output is x_t + v_t, not the free fall")
    p.add_argument("--spread-length", type=float, default=0.0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="the run's rows and settings (written whole)")
    args = p.parse_args(argv)
    if args.frames < 1 or args.iterations < 0:
        p.error("--frames must be at least 1 and --iterations not negative")
    result = fit(args)
    result["command"] = "tools/bank_fit.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.json:
        from pb4u.catalog import write_atomic
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        write_atomic(Path(args.json), json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
