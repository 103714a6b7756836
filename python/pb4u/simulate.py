"""Rollouts of the torch reference: per frame, body contact from pb4u_cpp, one network step,
Euler integration with pins, the divergence guard, and (optionally) the frame's physics terms."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

import pb4u_cpp
from pb4u.features import WorldEdges
from pb4u.graph import GarmentGraph
from pb4u.model import Pb4uModel, integrate
from pb4u.physics import EVALUATION, Contact, LossConfig, Material, energy_terms
from pb4u import defaults


@dataclass
class DivergenceLimits:
    """Where a step counts as diverged (the engine's pb4u::DivergenceLimits, same defaults); 0 turns
    a limit off, and non-finite positions are always caught."""
    max_stretch: float = 4.0   # largest edge length over its rest length
    max_speed: float = 50.0    # m/s, the fastest vertex
    drift_stretch: float = 1.5  # slow drift: the largest stretch above this ...
    drift_frames: int = 10      # ... for this many steps in a row (0 in either: off)


#: pb4u_cpp.Simulator keyword arguments that turn every divergence limit off (non-finite positions
#: are still caught): for runs that measure, not guard
GUARD_OFF = {"max_stretch": 0, "max_speed": 0, "drift_frames": 0}


class DivergenceError(RuntimeError):
    """A step's result is not finite or breaks a DivergenceLimits limit; the message is the engine's."""

    def __init__(self, reason: str, value: float, limit: float, vertex: int, steps: int = 0):
        self.reason, self.value, self.limit, self.vertex, self.steps = reason, value, limit, vertex, steps
        if reason == "nonfinite":
            text = f"vertex {vertex} became infinite or NaN."
        elif reason == "drift":
            text = (f"the garment has stayed stretched past {limit:g} times its rest length for {steps} frames in a row "
                    f"(now {value:g} at vertex {vertex}).")
        elif reason == "stretch":
            text = f"an edge at vertex {vertex} stretched to {value:g} times its rest length (limit {limit:g})."
        else:
            text = f"vertex {vertex} moved at {value:g} m/s (limit {limit:g} m/s)."
        super().__init__("The simulation diverged: " + text)


def guard_edges(graph: GarmentGraph) -> tuple[torch.Tensor, torch.Tensor]:
    """The edges the stretch guard measures and their rest lengths: those at least 1% as long as the
    mean edge (as pb4u::GuardEdges)."""
    e = graph.edges
    length = (graph.rest[e[:, 1]].double() - graph.rest[e[:, 0]].double()).norm(dim=-1)
    keep = (length >= 0.01 * length.mean()) & (length > 0)
    return e[keep], length[keep].to(graph.rest.dtype)


def check_step(x_next: torch.Tensor, x_t: torch.Tensor, guard: tuple[torch.Tensor, torch.Tensor], dt: float,
               limits: DivergenceLimits) -> dict:
    """Measures a step's result like pb4u::measure_step and raises DivergenceError like
    pb4u::check_step (non-finite first, then stretch, then speed). Returns the measures."""
    finite = torch.isfinite(x_next).all(dim=1)
    if not bool(finite.all()):
        raise DivergenceError("nonfinite", float("nan"), float("nan"), int((~finite).nonzero()[0]))
    speed = (x_next.double() - x_t.double()).norm(dim=1) / dt
    edges, rest = guard
    stretch = (x_next[edges[:, 1]] - x_next[edges[:, 0]]).norm(dim=-1) / rest
    i = int(stretch.argmax()) if len(stretch) else -1
    health = {"max_stretch": float(stretch[i]) if i >= 0 else 0.0, "max_speed": float(speed.max()),
              "stretch_vertex": int(edges[i, 0]) if i >= 0 else -1}
    if limits.max_stretch > 0 and health["max_stretch"] > limits.max_stretch:
        raise DivergenceError("stretch", health["max_stretch"], limits.max_stretch, health["stretch_vertex"])
    if limits.max_speed > 0 and health["max_speed"] > limits.max_speed:
        raise DivergenceError("speed", health["max_speed"], limits.max_speed, int(speed.argmax()))
    return health


class DivergenceGuard:
    """The guard of a sequence of steps (pb4u::DivergenceGuard): check_step's limits on each step and
    the drift limit, which counts the steps in a row whose largest stretch is above drift_stretch."""

    def __init__(self, graph: GarmentGraph, limits: DivergenceLimits):
        if min(limits.max_stretch, limits.max_speed, limits.drift_stretch, limits.drift_frames) < 0:
            raise ValueError("The divergence limits must not be negative (0 turns one off).")
        if 0 < limits.drift_stretch < 1:
            raise ValueError("The drift stretch is a ratio of lengths and must be at least 1 (0 turns it off), "
                             f"not {limits.drift_stretch:g}.")
        self.edges, self.limits, self.streak = guard_edges(graph), limits, 0

    def check(self, x_next: torch.Tensor, x_t: torch.Tensor, dt: float) -> dict:
        lim = self.limits
        drifting = lim.drift_stretch > 0 and lim.drift_frames > 0
        health = check_step(x_next, x_t, self.edges, dt, lim)
        self.streak = self.streak + 1 if drifting and health["max_stretch"] > lim.drift_stretch else 0
        if drifting and self.streak >= lim.drift_frames:
            raise DivergenceError("drift", health["max_stretch"], lim.drift_stretch, health["stretch_vertex"], self.streak)
        return health


@dataclass
class SceneState:
    """A garment on a (moving) body, in torch."""
    graph: GarmentGraph
    body_frames: np.ndarray | None      # (T×Vb×3) body positions per frame, or None
    body_faces: np.ndarray | None       # (Fb×3)
    dt: float = 1.0 / 30.0
    material: Material = field(default_factory=Material)
    friction: float = defaults.FRICTION
    acceleration: torch.Tensor = field(default_factory=lambda: torch.tensor([0.0, -9.81, 0.0]))
    pinned: torch.Tensor | None = None  # (V) bool; pinned vertices keep their start positions


class BodyTrack:
    """Two BVHs over the body, at t and t+1, refitted as frames advance."""

    def __init__(self, frames: np.ndarray, faces: np.ndarray):
        self.frames = np.ascontiguousarray(frames, np.float32)
        self.faces = np.asarray(faces, np.int32)
        self.now = pb4u_cpp.BodyQuery(self.frames[0], self.faces)
        self.next = pb4u_cpp.BodyQuery(self.frames[min(1, len(self.frames) - 1)], self.faces)
        self.frame = 0

    def frame_positions(self, t: int) -> np.ndarray:
        return self.frames[min(t, len(self.frames) - 1)]

    def seek(self, t: int) -> None:
        if t == self.frame:
            return
        self.frame = t
        self.now.update(self.frame_positions(t))
        self.next.update(self.frame_positions(t + 1))


def world_edges(query_now: pb4u_cpp.BodyQuery, body_faces: np.ndarray, body_now: np.ndarray, body_next: np.ndarray,
                x_t: torch.Tensor, radius: float) -> tuple[WorldEdges, Contact]:
    """World edges of the vertices with a body point within `radius` at t (the BVH `query_now`),
    and the contact at t with the body's motion over the frame (the same triangle and barycentric
    coordinates on `body_next`), for friction."""
    near = query_now.closest(np.ascontiguousarray(x_t.detach().cpu().numpy(), np.float32), radius)
    active = near["face"] >= 0
    # the engine's own interpolation, so that torch and C++ features agree bit for bit
    nxt = query_now.interpolate(body_next, near["face"], near["barycentric"])
    # the motion of the nearest point, from the same corners: exactly zero on a still body
    moved = nxt - query_now.interpolate(body_now, near["face"], near["barycentric"])
    dtype = x_t.dtype
    point = torch.as_tensor(near["point"], dtype=dtype)
    point_next = torch.as_tensor(nxt, dtype=dtype)
    normal = torch.as_tensor(near["normal"], dtype=dtype)
    idx = torch.as_tensor(np.nonzero(active)[0], dtype=torch.long)
    act = torch.as_tensor(active)
    motion = torch.as_tensor(moved, dtype=dtype) * act[:, None].to(dtype)
    contact = Contact(point=point, normal=normal, active=act, body_motion=motion)
    return WorldEdges(idx, point[idx], point_next[idx], normal[idx]), contact


def contact_next(query_next: pb4u_cpp.BodyQuery, x_next: torch.Tensor, radius: float) -> Contact:
    """Exact nearest body points at t+1 of candidate positions (for the collision term)."""
    near = query_next.closest(np.ascontiguousarray(x_next.detach().cpu().numpy(), np.float32), radius)
    return Contact(point=torch.as_tensor(near["point"], dtype=x_next.dtype),
                   normal=torch.as_tensor(near["normal"], dtype=x_next.dtype),
                   active=torch.as_tensor(near["face"] >= 0))


def contact_dict(contact: Contact) -> dict:
    """A physics.Contact as the dict pb4u_cpp's Energy, Newton and BlockDescent take."""
    out = {"point": np.ascontiguousarray(contact.point.numpy(), np.float32),
           "normal": np.ascontiguousarray(contact.normal.numpy(), np.float32),
           "active": np.ascontiguousarray(contact.active.numpy())}
    if contact.body_motion is not None:
        out["body_motion"] = np.ascontiguousarray(contact.body_motion.numpy(), np.float32)
    return out


class Refiner:
    """Block descent sweeps after the network's step (pb4u_sim --refine N): `sweeps` sweeps of
    pb4u_cpp.BlockDescent started at the network's result, on the potential pb4u_sim's solvers
    minimise (defaults.SOLVER_COLLISION_WEIGHT, defaults.COLLISION_EPSILON), with the friction contacts at t. No step
    filter (pb4u_sim's continuous collision pass) runs here."""

    def __init__(self, graph: GarmentGraph, sweeps: int, radius: float):
        if sweeps < 1:
            raise ValueError(f"a refiner needs at least one sweep, not {sweeps}")
        self.sweeps, self.radius = sweeps, radius
        self.solver = pb4u_cpp.BlockDescent(np.ascontiguousarray(graph.rest.numpy(), np.float32),
                                            np.ascontiguousarray(graph.faces.numpy(), np.int32))

    def __call__(self, x_guess: torch.Tensor, x: torch.Tensor, prev: torch.Tensor, dt: float,
                 acceleration: torch.Tensor, material: Material, friction: float,
                 body_next: pb4u_cpp.BodyQuery | None, contact_t: Contact | None,
                 pinned: torch.Tensor | None = None, targets: torch.Tensor | None = None) -> torch.Tensor:
        kwargs = dict(x0=np.ascontiguousarray(x_guess.detach().numpy(), np.float32), material=material.to_cpp(),
                      dt=dt, acceleration=[float(a) for a in acceleration], collision_weight=defaults.SOLVER_COLLISION_WEIGHT,
                      collision_epsilon=defaults.COLLISION_EPSILON, friction=friction if body_next is not None else 0.0,
                      body_next=body_next, iterations=self.sweeps, contact_radius=self.radius)
        if contact_t is not None and body_next is not None:
            kwargs["contact_t"] = contact_dict(contact_t)
        if pinned is not None and bool(pinned.any()):
            kwargs.update(pinned=pinned.numpy(), pin_targets=np.ascontiguousarray(targets.numpy(), np.float32))
        out, _ = self.solver.step(np.ascontiguousarray(x.detach().numpy(), np.float32),
                                  np.ascontiguousarray((x - prev).detach().numpy(), np.float32), **kwargs)
        return torch.as_tensor(out, dtype=x.dtype)


def push_out_mesh(query, points: np.ndarray, rest: np.ndarray, faces: np.ndarray,
                  margin: float = 2e-3) -> tuple[np.ndarray, dict]:
    """pb4u_sim's start pre-pass: the garment's vertices inside the body moved onto its surface
    (`margin` out), its edges relaxed back to at most max(rest length, given length) so that the
    garment is not torn, and what that carries inside pushed out again (pb4u_cpp.push_out with
    edges, whose rest lengths come from the engine's own rest geometry)."""
    rest = np.ascontiguousarray(rest, np.float32)
    topology = pb4u_cpp.build_topology(len(rest), np.ascontiguousarray(faces, np.int32))
    lengths = np.asarray(pb4u_cpp.rest_geometry(rest, topology).edge_lengths)
    return pb4u_cpp.push_out(query, np.ascontiguousarray(points, np.float32), margin,
                             edges=np.asarray(topology.edges), rest_lengths=lengths)


def push_out_start(scene: SceneState, x0: torch.Tensor) -> tuple[torch.Tensor, dict]:
    """Moves garment vertices that start inside the body out of it, as pb4u_sim does (push_out_mesh)."""
    if scene.body_frames is None:
        return x0, {"count": 0, "max_depth": 0.0}
    query = pb4u_cpp.BodyQuery(np.ascontiguousarray(scene.body_frames[0], np.float32), scene.body_faces)
    moved, report = push_out_mesh(query, x0.detach().numpy(), scene.graph.rest.detach().numpy(),
                                  scene.graph.faces.numpy())
    return torch.as_tensor(moved, dtype=x0.dtype), report


@torch.no_grad()
def rollout(model: Pb4uModel, scene: SceneState, frames: int, x0: torch.Tensor | None = None,
            losses: LossConfig | None = EVALUATION, steps: int | None = None,
            limits: DivergenceLimits | None = DivergenceLimits(), refine: int = 0) -> dict:
    """Simulates `frames` frames from the rest shape (or x0) after the push-out pre-pass; with
    `refine` > 0, each network step is followed by that many block descent sweeps (Refiner). Returns
    positions (frames+1 × V × 3) and, with `losses`, each term per frame (and their total). With
    `limits`, a step that diverges raises DivergenceError (its `frame` attribute says which);
    without, the rollout runs on whatever happens."""
    x = scene.graph.rest.clone() if x0 is None else x0.clone()
    x, report = push_out_start(scene, x)
    prev = x.clone()
    track = BodyTrack(scene.body_frames, scene.body_faces) if scene.body_frames is not None else None
    pinned = scene.pinned if scene.pinned is not None else torch.zeros(scene.graph.num_vertices, dtype=torch.bool)
    targets = x.clone()
    positions = [x.clone()]
    energies: dict[str, list[float]] = {}
    radius = model.config.contact_radius
    guard = DivergenceGuard(scene.graph, limits) if limits is not None else None
    refiner = Refiner(scene.graph, refine, radius) if refine > 0 else None
    for t in range(frames):
        if track is not None:
            track.seek(t)
            world, contact_t = world_edges(track.now, track.faces, track.frame_positions(t),
                                           track.frame_positions(t + 1), x, radius)
        else:
            world, contact_t = WorldEdges.empty(x.dtype), None
        update = model(scene.graph, x, prev, scene.dt, scene.acceleration, scene.material, scene.friction, pinned,
                       world, steps)
        x_next = integrate(x, prev, update, pinned, targets)
        if refiner is not None:
            x_next = refiner(x_next, x, prev, scene.dt, scene.acceleration, scene.material, scene.friction,
                             track.next if track is not None else None, contact_t, pinned, targets)
        if limits is not None:
            try:
                guard.check(x_next, x, scene.dt)
            except DivergenceError as e:
                e.frame = t + 1
                raise
        if losses is not None:
            for name, value in step_energy(scene, track, x, prev, x_next, contact_t, radius, losses).items():
                energies.setdefault(name, []).append(float(value))
        prev, x = x, x_next
        positions.append(x.clone())
    out = {"positions": torch.stack(positions), "push_out": report}
    if energies:
        out["energy"] = with_total(energies)
    return out


def with_total(energies: dict[str, list[float]]) -> dict[str, np.ndarray]:
    out = {k: np.asarray(v) for k, v in energies.items()}
    out["total"] = np.sum([np.asarray(v) for v in energies.values()], axis=0)
    return out


def step_energy(scene: SceneState, track: "BodyTrack | None", x, prev, x_next, contact_t, radius: float,
                losses: LossConfig) -> dict[str, torch.Tensor]:
    """The six terms of one frame x → x_next (track at that frame, contact_t from world_edges)."""
    c_next = contact_next(track.next, x_next, radius) if track is not None else None
    return energy_terms(x_next, x, x - prev, scene.graph, scene.material, scene.dt, scene.acceleration, losses,
                        c_next, contact_t)


@torch.no_grad()
def rollout_energy(scene: SceneState, positions: torch.Tensor, radius: float,
                   losses: LossConfig = EVALUATION) -> dict[str, np.ndarray]:
    """Each term per frame of a rollout made elsewhere (the C++ engine's positions, frames+1 × V × 3,
    starting at rest after the push-out), by the same code as `rollout`'s."""
    track = BodyTrack(scene.body_frames, scene.body_faces) if scene.body_frames is not None else None
    energies: dict[str, list[float]] = {}
    for t in range(positions.shape[0] - 1):
        x, x_next = positions[t], positions[t + 1]
        prev = positions[t - 1] if t > 0 else x
        if not torch.isfinite(x_next).all() or not torch.isfinite(x).all():
            for name in energies or dict.fromkeys(losses.terms):
                energies.setdefault(name, []).append(float("nan"))
            continue
        contact_t = None
        if track is not None:
            track.seek(t)
            _, contact_t = world_edges(track.now, track.faces, track.frame_positions(t), track.frame_positions(t + 1),
                                       x, radius)
        for name, value in step_energy(scene, track, x, prev, x_next, contact_t, radius, losses).items():
            energies.setdefault(name, []).append(float(value))
    return with_total(energies)
