"""Self-supervised training of the torch reference on a training data set (one resolution level).

    python -m pb4u.train --data data/train.h5 --out runs/full [--variant full] [--steps 50000]
    python -m pb4u.train --smoke --out /tmp/smoke        # a tiny model on a tiny mesh, seconds

The recipe follows the official one (REFERENCE §4), adapted to a CPU: Adam, lr × (0.5^(step/decay) +
0.01), gradient-norm clip 1.0, warm-up iterations that only gather the normalisers' statistics
(which go on gathering over the first normalizer_steps steps, so that they see moving garments and
not only garments at rest), rollouts of 1 + step/rollout_period frames (at most 5) with gradients
detached between frames, K drawn from 1..k_max at every step, the collision weight ramped from 5e3
to 5e5. Changes for a short CPU run: a tenth (not half) of the sequence starts settle with dt = 1/3
s on a still body, since one-step drapes were the largest source of early blow-ups; position noise
(σ = 3 mm) on x_t at the start of each rollout as in the official recipe, and on top of it each
sample keeps the state its last rollout left (the model trains on its own rollouts) and restarts
from rest when that state has gone bad (vertices inside the body, edges stretched 1.5×, non-finite)
or now and then at random. Materials, friction and wind (any direction) are drawn at random per
sequence; a share of the sequences hang from pins at the top of the garment on a still body, so that
the pinned input is trained. Checkpoints (latest.pt, and step_<N>.pt with --keep-every) make a run
resumable; the same seed and data give the same run.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

import pb4u_cpp
from pb4u.data import BuildConfig, Dataset, build
from pb4u.features import MATERIAL_RANGES
from pb4u.graph import GarmentGraph
from pb4u.model import ModelConfig, Pb4uModel, integrate, variant_config
from pb4u.physics import TERMS, LossConfig, Material, energy_terms, signed_distance, total
from pb4u.simulate import contact_next, world_edges


@dataclass
class TrainConfig:
    steps: int = 50000
    warmup: int = 100
    normalizer_steps: int = 1000      # the normalisers gather statistics over the first steps (warm-up included)
    lr: float = 5e-5
    lr_decay_steps: int = 10000
    clip: float = 1.0
    rollout_period: int = 5000
    rollout_max: int = 5
    settle_probability: float = 0.1
    settle_dt: float = 1.0 / 3.0
    wind_probability: float = 0.3
    wind_max: float = 4.0             # m/s²
    friction_max: float = 0.8
    collision_start: float = 5e3
    collision_end: float = 5e5
    collision_ramp: int = 25000
    checkpoint_every: int = 500
    keep_every: int = 0               # > 0: also keep step_<N>.pt every this many steps (equal-step comparisons)
    log_every: int = 50
    reset_probability: float = 0.02   # a sequence restarts from rest now and then
    pin_probability: float = 0.15     # a sequence hangs from pins (the top of the garment) on a still body
    pin_share_max: float = 0.08       # ... pinning up to this share of its vertices
    reset_inside_share: float = 0.1   # ... and whenever this share of its vertices ends inside the body
    reset_stretch: float = 1.5        # ... or an edge ends stretched beyond this ratio to its rest length
    noise: float = 3e-3               # m, Gaussian noise on the positions x_t at the start of each rollout
    seed: int = 0


def draw_material(rng: np.random.Generator) -> Material:
    values = {}
    for name, (lo, hi, log) in MATERIAL_RANGES.items():
        values[name] = float(np.exp(rng.uniform(np.log(lo), np.log(hi))) if log else rng.uniform(lo, hi))
    return Material(**values)


class Sequence:
    """The persistent state of one (garment, motion) sample."""

    def __init__(self, graph: GarmentGraph, frames: np.ndarray, faces: np.ndarray,
                 queries: tuple[pb4u_cpp.BodyQuery, pb4u_cpp.BodyQuery]):
        """`queries`: BVHs for the body now and next, shared by the sequences of one motion (each
        step moves them to its own frames before use)."""
        self.graph, self.frames, self.faces = graph, frames, faces
        self.now, self.next = queries
        self.frame = -1

    def reset(self, rng: np.random.Generator, config: TrainConfig) -> None:
        self.frame = 0
        self.x = self.graph.rest.clone()
        query = pb4u_cpp.BodyQuery(self.frames[0], self.faces)
        moved, _ = pb4u_cpp.push_out(query, np.ascontiguousarray(self.x.numpy(), np.float32), 2e-3)
        self.x = torch.as_tensor(moved)
        self.prev = self.x.clone()
        self.settling = rng.random() < config.settle_probability
        # now and then the garment hangs from its top on a still body: the pinned input is trained
        n = self.graph.num_vertices
        self.pinned = torch.zeros(n, dtype=torch.bool)
        self.still = False
        if rng.random() < config.pin_probability:
            share = float(rng.uniform(0.01, config.pin_share_max))
            y = self.x[:, 1]
            self.pinned = y >= torch.quantile(y, 1.0 - share)
            self.still = True
        self.targets = self.x.clone()
        self.material = draw_material(rng)
        self.friction = float(rng.uniform(0.0, config.friction_max))
        wind = np.zeros(3)
        if rng.random() < config.wind_probability:
            direction = rng.normal(size=3)  # any direction, up and down included
            wind = rng.uniform(0, config.wind_max) * direction / np.linalg.norm(direction)
        self.acceleration = torch.tensor([0.0, -9.81, 0.0]) + torch.as_tensor(wind, dtype=torch.float32)

    def bodies(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Body now, body next, and dt of the coming step (a settling step keeps the body still)."""
        if self.settling:
            return self.frames[0], self.frames[0], 1.0 / 3.0
        if self.still:
            return self.frames[0], self.frames[0], 1.0 / 30.0
        last = len(self.frames) - 1
        return self.frames[min(self.frame, last)], self.frames[min(self.frame + 1, last)], 1.0 / 30.0

    def done(self) -> bool:
        return self.frame >= len(self.frames) - 1


def edge_stretch(x: torch.Tensor, graph: GarmentGraph) -> torch.Tensor:
    """(E) edge length over rest length."""
    e = graph.edges
    rest = (graph.rest[e[:, 1]] - graph.rest[e[:, 0]]).norm(dim=-1).clamp_min(1e-12)
    return (x[e[:, 1]] - x[e[:, 0]]).norm(dim=-1) / rest


def training_k(model: Pb4uModel, rng: np.random.Generator) -> int:
    c = model.config
    if c.propagation == "none":
        return 0
    if c.fixed_k > 0:
        return c.fixed_k
    return int(rng.integers(1, c.k_max + 1))


def save_atomic(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def train(data_path: Path, out: Path, model_config: ModelConfig, config: TrainConfig, quiet: bool = False) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / "latest.pt"
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    data = Dataset(data_path)
    graphs = {}
    for g, _ in data.samples:
        if g not in graphs:
            v, f, _ = data.garment(g)
            graphs[g] = GarmentGraph.build(v, f)
    bodies = {}
    sequences = []
    for g, m in data.samples:
        if m not in bodies:
            body_name = data.motion(m)["body"]
            frames, faces = np.ascontiguousarray(data.body_frames(m), np.float32), data.body(body_name)["faces"]
            bodies[m] = (frames, faces, (pb4u_cpp.BodyQuery(frames[0], faces), pb4u_cpp.BodyQuery(frames[0], faces)))
        sequences.append(Sequence(graphs[g], *bodies[m]))
    if model_config.l_base <= 0:
        model_config = dataclasses.replace(model_config, l_base=float(np.mean([g.mean_edge_length for g in graphs.values()])))
    model = Pb4uModel(model_config)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    step, log = 0, []
    if checkpoint.exists():
        state = torch.load(checkpoint, weights_only=False)
        model = Pb4uModel(ModelConfig.from_json(state["model_config"]))
        model.load_state_dict(state["model"])
        optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
        optimizer.load_state_dict(state["optimizer"])
        step, log = state["step"], state["log"]
        rng = np.random.default_rng(config.seed + 7919 * step)
        torch.manual_seed(config.seed + 7919 * step)
    try:
        from tqdm import tqdm
        bar = tqdm(total=config.steps, initial=step, disable=quiet, file=sys.stderr, dynamic_ncols=True)
    except ImportError:  # pragma: no cover
        bar = None
    started = time.time()
    sums = {k: 0.0 for k in TERMS}
    count = 0
    while step < config.steps:
        warm = step < config.warmup
        # Statistics come from the model's own rollouts of moving bodies, not only from warm-up states at
        # rest: those have zero velocity, and a zero std would scale every later velocity by 1/epsilon.
        model.set_accumulating(step < max(config.warmup, config.normalizer_steps))
        progress = min(1.0, step / max(1, config.collision_ramp))
        losses = LossConfig(collision_weight=config.collision_start * (config.collision_end / config.collision_start) ** progress)
        for g in optimizer.param_groups:
            g["lr"] = config.lr * (0.5 ** (step / config.lr_decay_steps) + 0.01)
        seq = sequences[int(rng.integers(len(sequences)))]
        if seq.frame < 0 or seq.done() or warm or rng.random() < config.reset_probability:
            seq.reset(rng, config)
        length = min(config.rollout_max, 1 + step // config.rollout_period)
        optimizer.zero_grad()
        if config.noise > 0 and not warm:
            # the official position noise: x_t (and so v_t) perturbed, pins kept; the model learns to undo
            # stretched, bent and shaken states that its own rollouts would otherwise only meet at inference
            noise = torch.as_tensor(rng.normal(0.0, config.noise, size=tuple(seq.x.shape)), dtype=seq.x.dtype)
            seq.x = torch.where(seq.pinned[:, None], seq.x, seq.x + noise)
        for _ in range(length):
            body_now, body_next, dt = seq.bodies()
            seq.now.update(body_now)
            seq.next.update(body_next)
            world, contact_t = world_edges(seq.now, seq.faces, body_now, body_next, seq.x, model.config.contact_radius)
            update = model(seq.graph, seq.x, seq.prev, dt, seq.acceleration, seq.material, seq.friction, seq.pinned,
                           world, training_k(model, rng))
            x_next = integrate(seq.x, seq.prev, update, seq.pinned, seq.targets)
            after = contact_next(seq.next, x_next, model.config.contact_radius)
            terms = energy_terms(x_next, seq.x, seq.x - seq.prev, seq.graph, seq.material, dt, seq.acceleration,
                                 dataclasses.replace(losses, friction=seq.friction), after, contact_t)
            loss = total(terms)
            if not warm:
                loss.backward()
            for k, v in terms.items():
                sums[k] += float(v.detach())
            count += 1
            inside = float(((signed_distance(x_next.detach(), after) < 0) & after.active).float().mean())
            stretch = float(edge_stretch(x_next.detach(), seq.graph).max())
            if not torch.isfinite(x_next).all() or inside > config.reset_inside_share or stretch > config.reset_stretch:
                seq.frame = -1  # a state the model could not recover from: start this sequence again
                break
            seq.prev, seq.x = seq.x.detach(), x_next.detach()
            if seq.settling:
                seq.settling = False
                seq.prev = seq.x.clone()  # the settled shape starts at rest
            else:
                seq.frame += 1
            if seq.done():
                break
        if not warm:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.clip)
            optimizer.step()
        step += 1
        if step == config.warmup:
            for s in sequences:
                s.frame = -1  # states made by the untrained model are dropped
        if step % config.log_every == 0 or step == config.steps:
            row = {"step": step, "seconds": round(time.time() - started, 1),
                   **{k: v / max(count, 1) for k, v in sums.items()}}
            row["total"] = sum(row[k] for k in TERMS)
            log.append(row)
            if bar is not None:
                bar.set_postfix({k[:5]: f"{row[k]:.2e}" for k in ("total", *TERMS)})
            sums, count = {k: 0.0 for k in TERMS}, 0
        if bar is not None:
            bar.update(1)
        keep = config.keep_every > 0 and step % config.keep_every == 0
        if step % config.checkpoint_every == 0 or step == config.steps or keep:
            state = {"model": model.state_dict(), "model_config": model.config.to_json(),
                     "optimizer": optimizer.state_dict(), "step": step, "log": log,
                     "train_config": json.dumps(dataclasses.asdict(config)), "data": str(data_path)}
            save_atomic(state, checkpoint)
            if keep:
                save_atomic(state, out / f"step_{step}.pt")
    if bar is not None:
        bar.close()
    data.close()
    (out / "log.json").write_text(json.dumps(log, indent=1))
    return {"steps": step, "checkpoint": str(checkpoint), "last": log[-1] if log else {}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pb4u.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", help="training data set (python -m pb4u.data build --kind train)")
    p.add_argument("--out", required=True, help="run folder: latest.pt, log.json")
    p.add_argument("--variant", default="full", choices=["full", "no_propagation_control", "no_update_scaling", "mgn"])
    p.add_argument("--smoke", action="store_true", help="tiny model, tiny mesh, a few seconds (CI)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: leave a core free)")
    for f in dataclasses.fields(TrainConfig):
        p.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=None)
    for f in dataclasses.fields(ModelConfig):
        if f.name not in ("propagation", "scaling", "fixed_k", "l_base"):
            p.add_argument("--model-" + f.name.replace("_", "-"), type=type(f.default), default=None)
    p.add_argument("--model-l-base", type=float, default=0.0, help="reference edge length (default: the data's)")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    train_config = TrainConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
                                  if getattr(args, f.name) is not None})
    model_args = {f.name: getattr(args, "model_" + f.name) for f in dataclasses.fields(ModelConfig)
                  if getattr(args, "model_" + f.name, None) is not None}
    model_config = variant_config(ModelConfig(**model_args), args.variant)
    out = Path(args.out)
    data = Path(args.data) if args.data else None
    if args.smoke:
        out.mkdir(parents=True, exist_ok=True)
        data = out / "smoke.h5"
        if not data.exists():
            build(BuildConfig(kind="train", train_triangles=400, motions_per_kind=1, garment_types=("tshirt",),
                              max_frames=6), data)
        model_config = dataclasses.replace(model_config, latent=16, hidden_layers=1, mgn_layers=1, k_max=8)
        train_config = dataclasses.replace(train_config, steps=args.steps or 30, warmup=5, normalizer_steps=15,
                                           checkpoint_every=10,
                                           log_every=5, rollout_period=10)
    if data is None:
        p.error("--data is required unless --smoke")
    result = train(data, out, model_config, train_config, quiet=args.quiet)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
