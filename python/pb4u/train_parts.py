"""The pieces of the training (pb4u.train runs them): its configuration, the persistent rollout
sequences and their draws (materials, bodies, pins, free fall), the schedules (horizon, collision
weight, K, unroll length), the Newton teacher and its loss, the overfit test's gates and the
Newton state bank."""
from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

import pb4u_cpp
from pb4u.data import Dataset
from pb4u.features import MATERIAL_RANGES
from pb4u.graph import GarmentGraph
from pb4u.lowpass import LowPass
from pb4u.model import ModelConfig, Pb4uModel, integrate
from pb4u.physics import Material, masses
from pb4u.simulate import SceneState, contact_dict, push_out_mesh, rollout, world_edges
from pb4u import defaults


@dataclass
class TrainConfig:
    steps: int = 50000                # optimizer steps, one per frame
    loss: str = "teacher"             # "teacher", "newton_step", "unroll" or "hood" (the module docstring)
    warmup: int = 100                 # steps that only gather the normalisers' statistics
    normalizer_steps: int = 1000      # the normalisers gather statistics over the first steps (warm-up included)
    lr: float = 5e-5
    lr_decay_steps: int = 10000
    clip: float = 1.0
    horizon_start: int = 10           # a sequence restarts after this many frames of its own ...
    horizon_end: int = 120            # ... growing to this many over `horizon_steps`
    horizon_steps: int = 20000
    settle_probability: float = 0.0   # a share of the resets start with one settle step of settle_dt on a still body
    settle_dt: float = 1.0 / 3.0
    wind_probability: float = 0.3
    wind_max: float = 4.0             # m/s²
    friction_max: float = 0.8
    collision_start: float = defaults.TRAINING_COLLISION_WEIGHT      # the hood loss's collision weight, held ...
    collision_hold: int = 50000       # ... for this many steps (the official schedule), then ramped ...
    collision_end: float = defaults.SOLVER_COLLISION_WEIGHT        # ... to this ...
    collision_ramp: int = 25000       # ... over this many steps
    teacher_iterations: int = 3       # Newton iterations of the teacher's target
    teacher_advance: float = 0.5      # share of frames whose stored state advances with the teacher's result
    teacher_collision: float = defaults.SOLVER_COLLISION_WEIGHT    # the teacher's collision weight (the accuracy reference's)
    strain_weight: float = 1.0        # weight of the teacher loss's edge-strain term
    lowpass_length: float = 0.0       # > 0: the teacher loss's position term scores only the long-range part of the
                                      # error, S_ℓ(x_pred − x_target) of this length ℓ in metres (pb4u.lowpass), and
                                      # the refined state starts from the inertial prediction plus the low-passed step
    relative_floor: float = 0.0       # > 0: each teacher frame's loss is divided by its `inertial` reference (the same
                                      # position term for x_t + v_t) plus this floor, in the term's units ((1 mm)²):
                                      # every frame counts by how much of the inertial prediction's long-range error
                                      # it removes, not by the size of its correction (a few violent frames dominate
                                      # the plain mean)
    scene: str = ""                   # "GARMENT:MOTION" (e.g. tshirt/lv0:mannequin_arm_raise_0): train on that one sample
                                      # only, as the overfit test does (the default material, no wind, no pins) but
                                      # with its body moving: can the network fit one moving scene's frames?
    unroll_start: int = 1             # "unroll": frames the model rolls out from a bank state, growing ...
    unroll_end: int = 5               # ... to this many ...
    unroll_steps: int = 3000          # ... over this many steps, the gradient through the whole chain
    bank_frames: int = 150            # "unroll": frames of the converged Newton trajectory of each fixed scene
    teacher_share: float = 0.0        # "unroll": the share of steps that are a teacher frame on the persistent state
    refine: int = 0                   # > 0: the stored state advances with the network's result refined by this many
                                      # block descent sweeps (pb4u_sim --refine N: the loop the model is trained for)
    k_common: int = 32                # K drawn from 1..k_common ...
    k_tail: float = 0.1               # ... and with this probability from k_common+1..k_max
    checkpoint_every: int = 500
    keep_every: int = 0               # > 0: also keep step_<N>.pt every this many steps (equal-step comparisons)
    log_every: int = 50
    reset_probability: float = 0.01   # a sequence restarts from rest now and then
    body_girth_min: float = 0.9       # each sequence's body: the mannequin's girth (x and z about its
    body_girth_max: float = 1.15      # vertical axis) scaled by a factor drawn from [min, max] ...
    body_height_min: float = 0.95     # ... and its height (y, feet on the floor) by one from [min, max]
    body_height_max: float = 1.05
    pin_probability: float = 0.15     # a sequence hangs from pins (the top of the garment) on a still body
    free_probability: float = 0.1     # a sequence falls freely: its body is moved FREE_OFFSET away, out of reach
    pin_share_max: float = 0.08       # ... pinning up to this share of its vertices
    guard_stretch: float = 4.0        # a frame past these limits (the divergence guard's) is not backpropagated
    guard_speed: float = 50.0         # m/s
    reset_stretch: float = 1.5        # a stored state stretched beyond this restarts its sequence (hood loss)
    noise: float = 1e-3               # m, Gaussian noise on the input positions (the same on x_t and x_{t-1})
    gate_every: int = 0               # > 0: the overfit scene's rollout gates every this many steps
    seed: int = 0


def draw_material(rng: np.random.Generator) -> Material:
    values = {}
    for name, (lo, hi, log) in MATERIAL_RANGES.items():
        values[name] = float(np.exp(rng.uniform(np.log(lo), np.log(hi))) if log else rng.uniform(lo, hi))
    return Material(**values)


#: where a freely falling sequence's body goes (m): far beyond any contact radius
FREE_OFFSET = np.array([1000.0, 0.0, 0.0], np.float32)


class Sequence:
    """The persistent state of one (garment, motion) sample."""

    def __init__(self, graph: GarmentGraph, frames: np.ndarray, faces: np.ndarray,
                 queries: tuple[pb4u_cpp.BodyQuery, pb4u_cpp.BodyQuery], fixed: bool = False, moving: bool = False):
        """`queries`: BVHs for the body now and next, shared by the sequences of one motion (each
        step moves them to its own frames before use). `fixed`: one scene, always the same (the
        overfit test): the default material, no wind, no pins, the default friction, the body still
        unless `moving`."""
        self.graph, self.frames, self.faces = graph, frames, faces
        self.now, self.next = queries
        self.fixed, self.moving = fixed, moving
        self.shape = (1.0, 1.0)   # the body's girth and height factors
        self.free = False         # the body out of reach: the garment falls freely
        axis = frames[0].mean(0)
        self.axis = np.array([axis[0], 0.0, axis[2]], np.float32)  # the vertical axis the girth scales about
        self.frame = -1
        self.age = 0
        self.teacher = None

    def reset(self, rng: np.random.Generator, config: TrainConfig) -> None:
        self.frame, self.age = 0, 0
        self.free = False
        if not self.fixed:
            self.shape = (float(rng.uniform(config.body_girth_min, config.body_girth_max)),
                          float(rng.uniform(config.body_height_min, config.body_height_max)))
            # a garment in free space: with no contact the network must add nothing to the external
            # acceleration, which the sequences on a body alone never show it
            self.free = bool(rng.random() < config.free_probability)
        self.x = self.graph.rest.clone()
        query = pb4u_cpp.BodyQuery(self.body(0), self.faces)
        moved, _ = push_out_mesh(query, self.x.numpy(), self.graph.rest.numpy(), self.graph.faces.numpy())   # as pb4u_sim
        self.x = torch.as_tensor(moved)
        self.prev = self.x.clone()
        n = self.graph.num_vertices
        self.pinned = torch.zeros(n, dtype=torch.bool)
        self.targets = self.x.clone()
        if self.fixed:
            self.settling, self.still = False, not self.moving
            self.material, self.friction = Material(), defaults.FRICTION
            self.acceleration = torch.tensor([0.0, -9.81, 0.0])
            return
        self.settling = rng.random() < config.settle_probability
        # now and then the garment hangs from its top on a still body: the pinned input is trained
        self.still = False
        if not self.free and rng.random() < config.pin_probability:
            share = float(rng.uniform(0.01, config.pin_share_max))
            y = self.x[:, 1]
            self.pinned = y >= torch.quantile(y, 1.0 - share)
            self.still = True
        self.material = draw_material(rng)
        self.friction = float(rng.uniform(0.0, config.friction_max))
        wind = np.zeros(3)
        if rng.random() < config.wind_probability:
            direction = rng.normal(size=3)  # any direction, up and down included
            wind = rng.uniform(0, config.wind_max) * direction / np.linalg.norm(direction)
        self.acceleration = torch.tensor([0.0, -9.81, 0.0]) + torch.as_tensor(wind, dtype=torch.float32)

    def body(self, t: int) -> np.ndarray:
        """The body at frame t in this sequence's shape: girth scaled about the vertical axis through
        the first frame's centre, height scaled with the feet kept at y = 0."""
        frame = self.frames[min(t, len(self.frames) - 1)]
        if self.free:
            return np.ascontiguousarray(frame + FREE_OFFSET, np.float32)
        girth, height = self.shape
        if girth == 1.0 and height == 1.0:
            return frame
        scale = np.array([girth, height, girth], np.float32)
        return np.ascontiguousarray((frame - self.axis) * scale + self.axis, np.float32)

    def bodies(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Body now, body next, and dt of the coming step (a settling step keeps the body still)."""
        if self.settling:
            return self.body(0), self.body(0), 1.0 / 3.0
        if self.still:
            return self.body(0), self.body(0), 1.0 / 30.0
        return self.body(self.frame), self.body(self.frame + 1), 1.0 / 30.0

    def done(self, horizon: int) -> bool:
        return self.age >= horizon or (not self.still and self.frame >= len(self.frames) - 1)


def edge_stretch(x: torch.Tensor, graph: GarmentGraph) -> torch.Tensor:
    """(E) edge length over rest length."""
    e = graph.edges
    rest = (graph.rest[e[:, 1]] - graph.rest[e[:, 0]]).norm(dim=-1).clamp_min(1e-12)
    return (x[e[:, 1]] - x[e[:, 0]]).norm(dim=-1) / rest


def training_k(model: Pb4uModel, rng: np.random.Generator, config: TrainConfig) -> int:
    c = model.config
    if c.propagation == "none":
        return 0
    if c.fixed_k > 0:
        return c.fixed_k
    common = min(config.k_common, c.k_max)
    if common < c.k_max and rng.random() < config.k_tail:
        return int(rng.integers(common + 1, c.k_max + 1))
    return int(rng.integers(1, common + 1))


def horizon(config: TrainConfig, step: int) -> int:
    share = min(1.0, step / max(1, config.horizon_steps))
    return int(round(config.horizon_start + share * (config.horizon_end - config.horizon_start)))


def collision_weight(config: TrainConfig, step: int) -> float:
    if step < config.collision_hold:
        return config.collision_start
    progress = min(1.0, (step - config.collision_hold) / max(1, config.collision_ramp))
    return config.collision_start * (config.collision_end / config.collision_start) ** progress


def save_atomic(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def write_gates(out: Path, gates: list[dict]) -> None:
    """The overfit scene's gates at each evaluation, as gates.json beside the checkpoint (whole or not at all)."""
    tmp = out / "gates.json.tmp"
    tmp.write_text(json.dumps(gates, indent=1))
    os.replace(tmp, out / "gates.json")


class Teacher:
    """Targets from pb4u_cpp.Newton on the training's incremental potential, one solver per garment
    (its factorisation's analysis is kept across frames)."""

    def __init__(self, config: TrainConfig):
        self.config = config
        self.solvers: dict[int, pb4u_cpp.Newton] = {}
        self.seconds = 0.0
        self.calls = 0

    def target(self, seq: Sequence, dt: float, contact_t, start: torch.Tensor | None = None,
               iterations: int | None = None) -> tuple[torch.Tensor, dict]:
        key = id(seq.graph)
        if key not in self.solvers:
            self.solvers[key] = pb4u_cpp.Newton(np.ascontiguousarray(seq.graph.rest.numpy(), np.float32),
                                                np.ascontiguousarray(seq.graph.faces.numpy(), np.int32))
        solver = self.solvers[key]
        t0 = time.perf_counter()
        x_t = np.ascontiguousarray(seq.x.numpy(), np.float32)
        v_t = np.ascontiguousarray((seq.x - seq.prev).numpy(), np.float32)
        kwargs = dict(material=seq.material.to_cpp(), dt=dt, acceleration=[float(a) for a in seq.acceleration],
                      collision_weight=self.config.teacher_collision, friction=seq.friction, body_next=seq.next,
                      contact_t=contact_dict(contact_t) if contact_t is not None else None,
                      max_iterations=iterations or self.config.teacher_iterations,
                      # half the cost of the eigenvalue projection, as good per iteration on the body
                      # (docs/NEWTON_SPEED.md)
                      bending_projection="gauss_newton")
        if bool(seq.pinned.any()):
            kwargs.update(pinned=seq.pinned.numpy(), pin_targets=np.ascontiguousarray(seq.targets.numpy(), np.float32))
        if start is not None:
            kwargs["start"] = np.ascontiguousarray(start.detach().numpy(), np.float32)
        x, report = solver.step(x_t, v_t, **kwargs)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        return torch.as_tensor(x), report


def position_term(x_pred: torch.Tensor, x_target: torch.Tensor, graph: GarmentGraph, material: Material,
                  lowpass: LowPass | None = None) -> torch.Tensor:
    """Σ m |x_pred − x_target|² / (Σ m (1 mm)²); with `lowpass`, of the error's long-range part
    S_ℓ(x_pred − x_target) only."""
    m = masses(graph, material).to(x_pred.dtype)
    error = x_pred - x_target
    if lowpass is not None:
        error = lowpass.torch(error)
    return (m[:, None] * error.pow(2)).sum() / (m.sum() * 1e-6)


def teacher_loss(x_pred: torch.Tensor, x_target: torch.Tensor, graph: GarmentGraph, material: Material,
                 strain_weight: float, lowpass: LowPass | None = None) -> tuple[torch.Tensor, dict]:
    """position_term + w · mean((strain_pred − strain_target)²) / (1 %)²."""
    position = position_term(x_pred, x_target, graph, material, lowpass)
    strain = (edge_stretch(x_pred, graph) - edge_stretch(x_target, graph)).pow(2).mean() / 1e-4
    return position + strain_weight * strain, {"position": float(position.detach()), "strain": float(strain.detach())}


def load_sequences(data_path: Path, overfit: bool, scene: str = "") -> tuple[list[Sequence], Dataset]:
    """The training's sequences: one per sample of the data, the first only with `overfit` (its body
    still), or the one sample `scene` names ("GARMENT:MOTION", its body moving)."""
    data = Dataset(data_path)
    graphs, bodies, sequences = {}, {}, []
    samples = data.samples[:1] if overfit else data.samples
    if scene:
        garment, _, motion = scene.partition(":")
        samples = [(g, m) for g, m in data.samples if g == garment and m == motion]
        if not samples:
            data.close()
            raise ValueError(f"the training data has no sample '{scene}' (GARMENT:MOTION, e.g. "
                             f"{data.samples[0][0]}:{data.samples[0][1]})")
    for g, m in samples:
        if g not in graphs:
            v, f, _ = data.garment(g)
            graphs[g] = GarmentGraph.build(v, f)
        if m not in bodies:
            body_name = data.motion(m)["body"]
            frames, faces = np.ascontiguousarray(data.body_frames(m), np.float32), data.body(body_name)["faces"]
            bodies[m] = (frames, faces, (pb4u_cpp.BodyQuery(frames[0], faces), pb4u_cpp.BodyQuery(frames[0], faces)))
        sequences.append(Sequence(graphs[g], *bodies[m], fixed=overfit or bool(scene), moving=bool(scene)))
    return sequences, data


def overfit_gates(model: Pb4uModel, seq: Sequence, frames: int = 100, refine: int = 0) -> dict:
    """The drape gates of the overfit scene, on the model's own rollout of it (torch, guard off;
    with `refine`, each step refined by that many block descent sweeps):
    mean height drop from frame 30 to the last, p99 and largest edge stretch at the last frame,
    share of vertices inside the body there."""
    scene = SceneState(graph=seq.graph, body_frames=seq.frames[:1].repeat(frames + 2, axis=0), body_faces=seq.faces)
    was = model.training
    model.eval()
    out = rollout(model, scene, frames, losses=None, limits=None, refine=refine)
    model.train(was)
    x = out["positions"]
    last = x[-1]
    finite = bool(torch.isfinite(last).all())
    stretch = edge_stretch(last, seq.graph) if finite else torch.tensor([float("inf")])
    query = pb4u_cpp.BodyQuery(seq.frames[0], seq.faces)
    if finite:
        near = query.closest(np.ascontiguousarray(last.numpy(), np.float32), 0.05)
        active = near["face"] >= 0
        depth = ((last.numpy() - near["point"]) * near["normal"]).sum(-1)
        inside = float(((depth < 0) & active).mean())
    else:
        inside = 1.0
    drop = float(x[30, :, 1].mean() - last[:, 1].mean()) if finite and frames > 30 else float("inf")
    row = {"frames": frames, "refine": refine, "drop_m": drop, "p99_stretch": float(torch.quantile(stretch, 0.99)),
           "max_stretch": float(stretch.max()), "inside_share": inside}
    row["pass"] = bool(finite and abs(drop) <= 0.03 and row["p99_stretch"] <= 1.15 and row["max_stretch"] <= 1.3
                       and inside <= 0.01)
    return row


def make_bank(seq: Sequence, frames: int, path: Path) -> np.ndarray:
    """(frames+1 × V × 3) the converged Newton trajectory of a fixed sequence from its start
    (rest, pushed out of the body), cached in `path` (written whole or not at all)."""
    if path.exists():
        with np.load(path) as cached:
            if cached["positions"].shape[0] >= frames + 1:
                return cached["positions"][: frames + 1]
    rng = np.random.default_rng(0)
    seq.reset(rng, TrainConfig())
    solver = pb4u_cpp.Newton(np.ascontiguousarray(seq.graph.rest.numpy(), np.float32),
                             np.ascontiguousarray(seq.graph.faces.numpy(), np.int32))
    positions = [seq.x.numpy().copy()]
    for _ in range(frames):
        body_now, body_next, dt = seq.bodies()
        seq.now.update(body_now)
        seq.next.update(body_next)
        _, contact_t = world_edges(seq.now, seq.faces, body_now, body_next, seq.x, 0.03)
        x, report = solver.step(np.ascontiguousarray(seq.x.numpy(), np.float32),
                                np.ascontiguousarray((seq.x - seq.prev).numpy(), np.float32),
                                material=seq.material.to_cpp(), dt=dt,
                                acceleration=[float(a) for a in seq.acceleration], friction=seq.friction,
                                body_next=seq.next, contact_t=contact_dict(contact_t), max_iterations=300)
        seq.prev, seq.x = seq.x, torch.as_tensor(x)
        seq.frame += 1
        positions.append(x.copy())
    bank = np.stack(positions).astype(np.float32)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, positions=bank)
    os.replace(tmp, path)
    seq.frame = -1
    return bank


def unroll_length(config: TrainConfig, step: int) -> int:
    share = min(1.0, step / max(1, config.unroll_steps))
    return int(round(config.unroll_start + share * (config.unroll_end - config.unroll_start)))


def unroll_step(model: Pb4uModel, seq: Sequence, bank: torch.Tensor, config: TrainConfig, rng: np.random.Generator,
                step: int, warm: bool) -> tuple[torch.Tensor | None, dict, int]:
    """The model's own `unroll` frames from a bank state, scored against the bank frame by frame;
    returns the summed loss (None when the first frame already broke the guard's limits), its
    parts and the number of frames scored."""
    length = unroll_length(config, step)
    t = int(rng.integers(1, bank.shape[0] - length))
    x, prev = bank[t], bank[t - 1]
    body_now, body_next, dt = seq.bodies()
    seq.now.update(body_now)
    seq.next.update(body_next)
    radius = model.config.contact_radius
    loss, parts, scored = None, {"position": 0.0, "strain": 0.0}, 0
    for k in range(length):
        world, _ = world_edges(seq.now, seq.faces, body_now, body_next, x, radius)
        noise = torch.zeros_like(x)
        if config.noise > 0 and not warm and k == 0:
            noise = torch.as_tensor(rng.normal(0.0, config.noise, size=tuple(x.shape)), dtype=x.dtype)
        update = model(seq.graph, x + noise, prev + noise, dt, seq.acceleration, seq.material, seq.friction,
                       seq.pinned, world, training_k(model, rng, config))
        x_next = integrate(x, prev, update, seq.pinned, seq.targets)
        d = x_next.detach()
        if not torch.isfinite(d).all() or float(edge_stretch(d, seq.graph).max()) > config.guard_stretch:
            break
        frame_loss, frame_parts = teacher_loss(x_next, bank[t + k + 1], seq.graph, seq.material, config.strain_weight)
        loss = frame_loss if loss is None else loss + frame_loss
        for key in parts:
            parts[key] += frame_parts[key]
        scored += 1
        prev, x = x, x_next
    if scored:
        loss = loss / scored
        parts = {key: value / scored for key, value in parts.items()}
    return loss, parts, scored


def init_from_run(model_config: ModelConfig, source: Path, parametrisation: int | None) -> tuple[ModelConfig, dict]:
    """The configuration and weights of another run's checkpoint, to start a new run from (its
    parametrisation replaced by `parametrisation` when given)."""
    state = torch.load(source, weights_only=False)
    config = ModelConfig.from_json(state["model_config"])
    if parametrisation is not None:
        config = dataclasses.replace(config, parametrisation=parametrisation)
    return config, state["model"]


def load_matching(model: Pb4uModel, weights: dict) -> None:
    """Copies every tensor of `weights` whose shape matches the model's; a layer that has grown in its
    first dimension (a decoder with more outputs) takes the old rows first, the new ones keep their
    initial values (zero for the decoder)."""
    own = model.state_dict()
    for key, value in weights.items():
        if key not in own:
            continue
        if own[key].shape == value.shape:
            own[key] = value.clone()
        elif own[key].dim() >= 1 and own[key].shape[1:] == value.shape[1:] and own[key].shape[0] > value.shape[0]:
            own[key][: value.shape[0]] = value
    model.load_state_dict(own)
