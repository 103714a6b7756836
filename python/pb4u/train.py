"""Training of the torch reference on a training data set (one resolution level).

    python -m pb4u.train --data data/train.h5 --out runs/full [--variant full] [--steps 50000] [--loss teacher]
    python -m pb4u.train --overfit --out runs/overfit        # one scene until its own rollout drapes (minutes)
    python -m pb4u.train --smoke --out /tmp/smoke            # a tiny model on a tiny mesh, seconds
    python -m pb4u.train --data data/train.h5 --scene tshirt/lv0:mannequin_arm_raise_0 --out runs/one   # one moving scene

The model learns on its *own* rollout states: each (garment, motion) sample keeps the state its
last frames left, so the network meets, and learns to correct, its own drift. Every frame is one
optimizer step (Adam, lr × (0.5^(step/decay) + 0.01), gradient-norm clip). Three losses:

  teacher      (default) x_target = `teacher_iterations` projected Newton iterations of
               pb4u_cpp.Newton on the same incremental potential from the same state; loss
               Σ m_i |x_pred − x_target|² / (Σ m_i σ²) with σ = 1 mm, plus the squared error of each
               edge's strain (σ = 1%); no gradient through the target. On a share of the frames
               (`teacher_advance`) the stored state advances with the teacher's result, so states
               stay physical. With `lowpass_length` ℓ > 0 the position term scores only the
               error's long-range part S_ℓ(x_pred − x_target) (pb4u.lowpass: what block descent
               sweeps are slow to make), and the refined state's sweeps start from the inertial
               prediction plus the low-passed step. With `relative_floor` f > 0 each frame's loss is
               divided by the same term of x_t + v_t plus f, so that calm frames count as much as
               violent ones.
  newton_step  the Newton-preconditioned variant: the target is one Newton iteration started at
               x_pred itself (its gradient is M H⁻¹ ∇E).
  unroll       for fixed scenes (--overfit): a bank of the scene's converged Newton trajectory;
               from a bank state the model rolls out `unroll` frames on its own (the gradient
               through the whole chain), each frame scored like the teacher's loss against the
               bank's frame, so that the model learns to come back to the physical trajectory from
               its own errors. No solver runs during training, except on the share `teacher_share`
               of the steps, which are teacher frames on the sequence's persistent state (the
               states the model's own long rollouts reach, which the bank does not hold).
  hood         the paper's self-supervised loss: the incremental potential of x_pred (physics.py),
               with the collision weight held at 5e3 until `collision_hold` steps (the official
               schedule), then ramped.

Inputs get 1 mm Gaussian noise, the same offset on x_t and x_{t−1} (the velocity stays clean), on
the network's input only: the integration and the loss use the clean state. A frame whose result
is not finite or breaks the divergence guard's limits is not backpropagated. K is drawn from
1..k_common, with a share `k_tail` from the rest up to k_max. Materials, friction and wind (any
direction) are drawn per sequence, and so is the body's shape (the mannequin's girth and height
scaled by factors from stated ranges); a share of the sequences hang from pins on a still body.
Checkpoints (latest.pt, and step_<N>.pt with --keep-every) make a run resumable; the same seed and
data give the same run.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pb4u.data import BuildConfig, build
from pb4u.model import ModelConfig, Pb4uModel, integrate, variant_config
from pb4u.physics import TERMS, LossConfig, energy_terms, total
from pb4u.lowpass import LowPass
from pb4u.simulate import Refiner, contact_next, world_edges


# the training's pieces, here for callers
from pb4u.train_parts import (  # noqa: F401
    TrainConfig, Sequence, Teacher, FREE_OFFSET, draw_material, edge_stretch, training_k, horizon,
    collision_weight, save_atomic, write_gates, teacher_loss, position_term, load_sequences, overfit_gates,
    make_bank, unroll_length, unroll_step, init_from_run, load_matching)


def train(data_path: Path, out: Path, model_config: ModelConfig, config: TrainConfig, quiet: bool = False,
          overfit: bool = False, init_from: Path | None = None) -> dict:
    if config.loss not in ("teacher", "newton_step", "unroll", "hood"):
        raise ValueError(f"unknown loss '{config.loss}'; choose teacher, newton_step, unroll or hood")
    if config.loss == "unroll" and not overfit:
        raise ValueError("the unroll loss needs a fixed scene's trajectory bank: use it with --overfit")
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / "latest.pt"
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    sequences, data = load_sequences(data_path, overfit, config.scene)
    start_weights = None
    if init_from is not None and not checkpoint.exists():
        model_config, start_weights = init_from_run(model_config, init_from, model_config.parametrisation)
    # the loop the network is trained for is part of the model: pb4u_sim runs it so by default
    model_config = dataclasses.replace(model_config, refine=config.refine)
    if model_config.l_base <= 0:
        model_config = dataclasses.replace(
            model_config, l_base=float(np.mean([s.graph.mean_edge_length for s in sequences])))
    model = Pb4uModel(model_config)
    if start_weights is not None:
        load_matching(model, start_weights)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    step, log, gates = 0, [], []
    if checkpoint.exists():
        state = torch.load(checkpoint, weights_only=False)
        model = Pb4uModel(dataclasses.replace(ModelConfig.from_json(state["model_config"]), refine=config.refine))
        model.load_state_dict(state["model"])
        optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
        optimizer.load_state_dict(state["optimizer"])
        step, log, gates = state["step"], state["log"], state.get("gates", [])
        rng = np.random.default_rng(config.seed + 7919 * step)
        torch.manual_seed(config.seed + 7919 * step)
    teacher = Teacher(config)
    refiners: dict[int, Refiner] = {}
    lowpasses: dict[int, LowPass] = {}

    def lowpass_of(graph) -> LowPass | None:
        """The garment's low-pass filter of the configured length (None: the loss scores the whole error)."""
        if config.lowpass_length <= 0:
            return None
        if id(graph) not in lowpasses:
            lowpasses[id(graph)] = LowPass(graph, config.lowpass_length)
        return lowpasses[id(graph)]
    bank = None
    if config.loss == "unroll":
        bank = torch.as_tensor(make_bank(sequences[0], config.bank_frames, out / "bank.npz"))
    try:
        from tqdm import tqdm
        bar = tqdm(total=config.steps, initial=step, disable=quiet, file=sys.stderr, dynamic_ncols=True)
    except ImportError:  # pragma: no cover
        bar = None
    started = time.time()
    # teacher losses also log two references for the position term: `coast`, the inertial prediction
    # moved by the external acceleration (what an untrained network gives), and `inertial`, x_t + v_t
    # (where pb4u_sim's sweeps start when the network's step loses the start search)
    names = TERMS if config.loss == "hood" else ("position", "strain", "coast", "inertial", "ratio")
    sums = {k: 0.0 for k in names}
    count = skipped = 0
    seq = None

    def learn(loss: torch.Tensor, parts: dict) -> bool:
        """One optimizer step on a finite loss; False (and nothing changed) otherwise."""
        nonlocal count
        if not torch.isfinite(loss):
            return False
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.clip)
        optimizer.step()
        for k in names:
            sums[k] += parts.get(k, 0.0)
        count += 1
        return True

    while step < config.steps:
        warm = step < config.warmup
        model.set_accumulating(step < max(config.warmup, config.normalizer_steps))
        for g in optimizer.param_groups:
            g["lr"] = config.lr * (0.5 ** (step / config.lr_decay_steps) + 0.01)
        # one sequence carries on for a few frames before another is drawn
        if seq is None or rng.random() < 0.2:
            seq = sequences[int(rng.integers(len(sequences)))]
        if seq.frame < 0 or seq.done(horizon(config, step)) or warm or rng.random() < config.reset_probability:
            seq.reset(rng, config)
        if bank is not None and not (config.teacher_share > 0 and rng.random() < config.teacher_share):
            optimizer.zero_grad()
            loss, parts, scored = unroll_step(model, seq, bank, config, rng, step, warm)
            learned = not warm and loss is not None and learn(loss, parts)
            skipped += int(not warm and not learned)
            step += 1
        else:
            body_now, body_next, dt = seq.bodies()
            seq.now.update(body_now)
            seq.next.update(body_next)
            radius = model.config.contact_radius
            world, contact_t = world_edges(seq.now, seq.faces, body_now, body_next, seq.x, radius)
            noise = torch.zeros_like(seq.x)
            if config.noise > 0 and not warm:
                noise = torch.as_tensor(rng.normal(0.0, config.noise, size=tuple(seq.x.shape)), dtype=seq.x.dtype)
                noise = torch.where(seq.pinned[:, None], torch.zeros_like(noise), noise)
            optimizer.zero_grad()
            update = model(seq.graph, seq.x + noise, seq.prev + noise, dt, seq.acceleration, seq.material, seq.friction,
                           seq.pinned, world, training_k(model, rng, config))
            x_pred = integrate(seq.x, seq.prev, update, seq.pinned, seq.targets)
            detached = x_pred.detach()
            stretch = float(edge_stretch(detached, seq.graph).max()) if torch.isfinite(detached).all() else float("inf")
            speed = float((detached - seq.x).norm(dim=1).max()) / dt if math.isfinite(stretch) else float("inf")
            healthy = stretch <= config.guard_stretch and speed <= config.guard_speed
            target = None
            if config.loss == "hood":
                after = contact_next(seq.next, x_pred, radius)
                losses = LossConfig(collision_weight=collision_weight(config, step), friction=seq.friction)
                terms = energy_terms(x_pred, seq.x, seq.x - seq.prev, seq.graph, seq.material, dt, seq.acceleration,
                                     losses, after, contact_t)
                loss = total(terms)
                parts = {k: float(v.detach()) for k, v in terms.items()}
            else:
                start = detached if config.loss == "newton_step" and healthy else None
                target, _ = teacher.target(seq, dt, contact_t, start=start,
                                           iterations=1 if start is not None else None)
                loss, parts = teacher_loss(x_pred, target, seq.graph, seq.material, config.strain_weight,
                                           lowpass_of(seq.graph))
                with torch.no_grad():
                    coast = integrate(seq.x, seq.prev, (seq.acceleration * dt * dt).to(seq.x.dtype).expand_as(seq.x),
                                      seq.pinned, seq.targets)
                    inertial = integrate(seq.x, seq.prev, torch.zeros_like(seq.x), seq.pinned, seq.targets)
                    lowpass = lowpass_of(seq.graph)
                    for name, x_ref in (("coast", coast), ("inertial", inertial)):
                        parts[name] = float(position_term(x_ref, target, seq.graph, seq.material, lowpass))
                # the frame's own share of the inertial prediction's error that remains, with a floor (that
                # of relative_floor, or (1 mm)²) so that frames the inertial prediction already gets right do
                # not swamp it: its mean over a window is the log's `ratio` (position / inertial there is a
                # ratio of means, which the largest corrections decide)
                floor = config.relative_floor if config.relative_floor > 0 else 1.0
                parts["ratio"] = parts["position"] / (parts["inertial"] + floor)
                if config.relative_floor > 0:
                    loss = loss / (parts["inertial"] + config.relative_floor)
            # a frame that broke the guard's limits teaches nothing but its own blow-up
            learned = not warm and healthy and learn(loss, parts)
            skipped += int(not warm and not learned)
            # advance the stored state: the model's own result (refined, with `refine`), or on a share
            # of frames the teacher's
            use_teacher = target is not None and (not healthy or rng.random() < config.teacher_advance)
            nxt = target if use_teacher else detached
            if not use_teacher and config.refine > 0 and healthy:
                key = id(seq.graph)
                if key not in refiners:
                    refiners[key] = Refiner(seq.graph, config.refine, radius)
                start = detached
                lowpass = lowpass_of(seq.graph)
                if lowpass is not None:   # the sweeps start where the low-passed step puts them
                    x0 = 2 * seq.x - seq.prev   # the inertial prediction
                    start = x0 + torch.as_tensor(lowpass.apply((detached - x0).numpy()), dtype=detached.dtype)
                    start = torch.where(seq.pinned[:, None], detached, start)
                nxt = refiners[key](start, seq.x, seq.prev, dt, seq.acceleration, seq.material, seq.friction,
                                    seq.next, contact_t, seq.pinned, seq.targets)
            bad = not torch.isfinite(nxt).all() or (config.loss == "hood" and stretch > config.reset_stretch)
            if bad or (target is None and not healthy):
                seq.frame = -1
            else:
                seq.prev, seq.x = seq.x, nxt
                if seq.settling:
                    seq.settling = False
                    seq.prev = seq.x.clone()  # the settled shape starts at rest
                else:
                    seq.frame += 1
                    seq.age += 1
            step += 1
        if step == config.warmup:
            for q in sequences:
                q.frame = -1  # states made during the warm-up are dropped
        if step % config.log_every == 0 or step == config.steps:
            row = {"step": step, "seconds": round(time.time() - started, 1), "skipped": skipped,
                   "horizon": horizon(config, step), **{k: v / max(count, 1) for k, v in sums.items()}}
            if config.loss == "hood":
                row["total"] = sum(row[k] for k in TERMS)
            else:
                row["total"] = row["position"] + config.strain_weight * row["strain"]
                row["teacher_ms"] = round(1000 * teacher.seconds / max(1, teacher.calls), 1)
            log.append(row)
            if bar is not None:
                bar.set_postfix({k[:5]: f"{row[k]:.2e}" for k in ("total", *names)})
            sums, count, skipped = {k: 0.0 for k in names}, 0, 0
        if bar is not None:
            bar.update(1)
        if overfit and config.gate_every > 0 and step % config.gate_every == 0:
            row = {"step": step, **overfit_gates(model, sequences[0], refine=config.refine)}
            gates.append(row)
            if not quiet:
                print(json.dumps(row), file=sys.stderr, flush=True)
        keep = config.keep_every > 0 and step % config.keep_every == 0
        if step % config.checkpoint_every == 0 or step == config.steps or keep:
            state = {"model": model.state_dict(), "model_config": model.config.to_json(),
                     "optimizer": optimizer.state_dict(), "step": step, "log": log, "gates": gates,
                     "train_config": json.dumps(dataclasses.asdict(config)), "data": str(data_path),
                     "overfit": overfit}
            save_atomic(state, checkpoint)
            if gates:
                write_gates(out, gates)
            if keep:
                save_atomic(state, out / f"step_{step}.pt")
        if overfit and gates and gates[-1]["step"] == step and gates[-1]["pass"]:
            break
    if bar is not None:
        bar.close()
    data.close()
    (out / "log.json").write_text(json.dumps(log, indent=1))
    result = {"steps": step, "checkpoint": str(checkpoint), "last": log[-1] if log else {}}
    if gates:
        result["gates"] = gates[-1]
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pb4u.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", help="training data set (python -m pb4u.data build --kind train)")
    p.add_argument("--out", required=True, help="run folder: latest.pt, log.json")
    p.add_argument("--variant", default="full", choices=["full", "no_propagation_control", "no_update_scaling", "mgn"])
    p.add_argument("--smoke", action="store_true", help="tiny model, tiny mesh, a few seconds (CI)")
    p.add_argument("--overfit", action="store_true",
                   help="one scene (the training t-shirt on the still mannequin, one material) until the model's own "
                        "100-frame rollout of it passes the drape gates; builds its scene when --data is not given")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: leave a core free)")
    p.add_argument("--parametrisation", type=int, choices=(1, 2, 3), default=None,
                   help="the model's input/output parametrisation (model.py; default 2)")
    p.add_argument("--init-from", default=None,
                   help="a checkpoint (latest.pt) to start a new run from: its model configuration and every weight "
                        "whose shape fits, with the parametrisation of --parametrisation (default 2)")

    def kind(default):
        """The option's parser: a flag's value is on/off (1, true, yes / 0, false, no), others their type's."""
        if not isinstance(default, bool):
            return type(default)

        def flag(text: str) -> bool:
            if text.lower() not in ("1", "true", "yes", "on", "0", "false", "no", "off"):
                raise argparse.ArgumentTypeError(f"'{text}' is not on or off (1 / 0, true / false)")
            return text.lower() in ("1", "true", "yes", "on")
        return flag
    for f in dataclasses.fields(TrainConfig):
        p.add_argument("--" + f.name.replace("_", "-"), type=kind(f.default), default=None)
    for f in dataclasses.fields(ModelConfig):
        if f.name not in ("propagation", "scaling", "fixed_k", "l_base", "parametrisation"):
            p.add_argument("--model-" + f.name.replace("_", "-"), type=kind(f.default), default=None)
    p.add_argument("--model-l-base", type=float, default=0.0, help="reference edge length (default: the data's)")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    train_config = TrainConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
                                  if getattr(args, f.name) is not None})
    model_args = {f.name: getattr(args, "model_" + f.name) for f in dataclasses.fields(ModelConfig)
                  if getattr(args, "model_" + f.name, None) is not None}
    if args.parametrisation is not None:
        model_args["parametrisation"] = args.parametrisation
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
                                           checkpoint_every=10, log_every=5, horizon_start=3, horizon_end=5,
                                           horizon_steps=20)
    if args.overfit:
        out.mkdir(parents=True, exist_ok=True)
        if data is None:
            data = out / "overfit.h5"
            if not data.exists():
                build(BuildConfig(kind="train", motions_per_kind=1, garment_types=("tshirt",), max_frames=2), data)
        if args.gate_every is None:
            train_config = dataclasses.replace(train_config, gate_every=250)
    if data is None:
        p.error("--data is required unless --smoke or --overfit")
    result = train(data, out, model_config, train_config, quiet=args.quiet, overfit=args.overfit,
                   init_from=Path(args.init_from) if args.init_from else None)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
