"""How far one frame's result is from that frame's optimum, by the incremental potential E that
training minimises and Newton minimises by iteration:

    relative gap = (E − E*) / (E₀ − E*)

E* is the converged Newton energy of the frame (pb4u_cpp.Newton), E₀ the energy of the inertial
prediction x_t + v_t; 0 is the optimum, 1 is no better than inertia alone. Contacts at t+1 are
found at each priced result; friction contacts at t once per frame start. A frame may have no
body (free space): then there are no contacts and no collision or friction term.

tools/accuracy_vs_time.py (the study of every method against this optimum) and
tools/model_gates.py (the single-frame gates of a weight file) price frames with this module.
"""
from __future__ import annotations

import time

import numpy as np

import pb4u_cpp
from pb4u.simulate import GUARD_OFF
from pb4u import defaults

CONVERGED = 1000             # iteration cap of "converged" (it stops at the gradient tolerance)
TRAINING = {"collision_weight": defaults.SOLVER_COLLISION_WEIGHT, "collision_epsilon": defaults.COLLISION_EPSILON}     # the potential Newton minimises
HOOD = {"collision_weight": 1.0, "collision_epsilon": 1e-3}         # the evaluation convention
RADIUS = 0.03                # m, contact radius (the shipped model's and Newton's)
FRICTION = defaults.FRICTION
GRAVITY = (0.0, -9.81, 0.0)
TERMS = ("stretching", "bending", "gravity", "inertia", "collision", "friction")


class Frame:
    """One frame start with everything every method needs: the state and, unless the garment is
    in free space (body_now None), the body at t and t+1."""

    def __init__(self, x_t, x_prev, body_now=None, body_next=None, faces=None):
        self.x_t = np.ascontiguousarray(x_t, np.float32)
        self.x_prev = np.ascontiguousarray(x_prev, np.float32)
        self.v_t = self.x_t - self.x_prev
        self.query_faces = faces
        if body_now is None:
            self.body_now = self.body_next = None
            self.query_now = self.query_next = None
            self.contact_t = None
            return
        self.body_now = np.ascontiguousarray(body_now, np.float32)
        self.body_next = np.ascontiguousarray(body_next, np.float32)
        self.query_now = pb4u_cpp.BodyQuery(self.body_now, faces)
        self.query_next = pb4u_cpp.BodyQuery(self.body_next, faces)
        # friction contacts at t, with the body's motion at each contact point
        c = self.query_now.closest(self.x_t, RADIUS)
        active = c["face"] >= 0
        face = np.where(active, c["face"], 0).astype(np.int32)
        motion = (self.query_now.interpolate(self.body_next, face, c["barycentric"])
                  - self.query_now.interpolate(self.body_now, face, c["barycentric"]))
        motion[~active] = 0
        self.contact_t = {"point": c["point"], "normal": c["normal"], "active": active, "body_motion": motion}


def energies(energy_model, frame: Frame, x: np.ndarray, dt: float, conventions: tuple[dict, ...]) -> list[float]:
    """The total of the six terms at x under each convention, with contacts at t+1 found once, at
    x itself."""
    x = np.ascontiguousarray(x, np.float32)
    if not np.isfinite(x).all():
        return [float("inf")] * len(conventions)
    c = frame.query_next.closest(x, RADIUS) if frame.query_next is not None else None
    return [float(sum(t[k] for k in TERMS)) for t in energy_terms(energy_model, frame, x, dt, c, conventions)]


def energy_terms(energy_model, frame: Frame, x: np.ndarray, dt: float, closest: dict | None,
                 conventions: tuple[dict, ...]) -> list[dict]:
    """The six terms at x under each convention, with the contacts at t+1 of `closest` (found at x;
    None: no body)."""
    contact_next = (None if closest is None else
                    {"point": closest["point"], "normal": closest["normal"], "active": closest["face"] >= 0})
    return [energy_model.terms(x, frame.x_t, frame.v_t, dt=dt, acceleration=GRAVITY, friction=FRICTION,
                               contact_next=contact_next, contact_t=frame.contact_t, **convention)
            for convention in conventions]


def energy(energy_model, frame: Frame, x: np.ndarray, dt: float, convention: dict) -> float:
    """The total of the six terms at x under one convention."""
    return energies(energy_model, frame, x, dt, (convention,))[0]


def newton_step(solver, frame: Frame, dt: float, iterations: int):
    """Newton on the frame with at most `iterations` iterations: (x, ms, report)."""
    started = time.perf_counter()
    x, report = solver.step(frame.x_t, frame.v_t, dt=dt, acceleration=GRAVITY, friction=FRICTION,
                            body_next=frame.query_next, contact_t=frame.contact_t, max_iterations=iterations,
                            contact_radius=RADIUS, **TRAINING)
    return x, 1000.0 * (time.perf_counter() - started), report


def relative_gap(e: float, e_star: float, e_zero: float) -> float:
    """(E − E*) / (E₀ − E*); infinite where E is not finite or the frame has no room (E₀ ≤ E*)."""
    return (e - e_star) / (e_zero - e_star) if np.isfinite(e) and e_zero - e_star > 0 else float("inf")


class GnnMethod:
    """The C++ engine on one garment with a weight file, the divergence guard off."""

    def __init__(self, name: str, weights: str, rest, faces, k: int = 0, scaling: str = "", trained: bool = True,
                 refine: int = 0):   # 0: the network alone, whatever the weights were trained with
        self.name, self.trained = name, trained
        self.sim = pb4u_cpp.Simulator(weights, rest, faces, k=k, scaling=scaling, refine=refine, **GUARD_OFF)
        self.k = self.sim.k

    def step(self, frame: Frame, dt: float):
        """The frame's result and the faster of two timed calls (ms)."""
        times = []
        for _ in range(2):   # the first call of a frame pays for nothing the second does not; keep the faster
            started = time.perf_counter()
            x = self.sim.step(frame.x_t, frame.x_prev, dt=dt, acceleration=GRAVITY, friction=FRICTION,
                              body=frame.query_now, body_next=frame.body_next)
            times.append(1000.0 * (time.perf_counter() - started))
        return np.array(x), min(times)


class BlockDescentMethod:
    """Vertex block descent (pb4u_cpp.BlockDescent) on the frame's potential: `iterations` sweeps
    from the inertial prediction, or, given a GnnMethod, from the lowest potential of the network's
    result and the inertial prediction, as pb4u_sim --refine N starts (refinement: its time includes
    the network's)."""

    def __init__(self, name: str, rest, faces, iterations: int, gnn: GnnMethod | None = None):
        self.name, self.iterations, self.gnn, self.trained = name, iterations, gnn, True
        self.solver = pb4u_cpp.BlockDescent(np.ascontiguousarray(rest, np.float32), np.ascontiguousarray(faces, np.int32))

    def step(self, frame: Frame, dt: float, guess: tuple[np.ndarray, float] | None = None):
        """The frame's result and its time (ms). `guess`: a network's (result, ms) on this frame,
        when the caller has it already (the sweeps then start by the start search from it)."""
        x0, ms = None, 0.0
        if guess is not None:
            x0, ms = guess
        elif self.gnn is not None:
            x0, ms = self.gnn.step(frame, dt)
        started = time.perf_counter()
        x, _ = self.solver.step(frame.x_t, frame.v_t, x0=x0, dt=dt, acceleration=GRAVITY, friction=FRICTION,
                                body_next=frame.query_next, contact_t=frame.contact_t, iterations=self.iterations,
                                contact_radius=RADIUS, start_search=x0 is not None, **TRAINING)
        return np.array(x), ms + 1000.0 * (time.perf_counter() - started)


def single_frame_gap(weights: str, rest, faces, frame: Frame, dt: float = 1.0 / 30.0, refine: int = 0) -> dict:
    """The GNN's relative gap on one frame start (with `refine`, its step followed by that many block
    descent sweeps, as pb4u_sim --refine N): E of its result, E*, E₀ and Newton's report."""
    rest = np.ascontiguousarray(rest, np.float32)
    faces = np.ascontiguousarray(faces, np.int32)
    x_gnn, ms = GnnMethod("gnn", weights, rest, faces, refine=refine).step(frame, dt)
    x_star, _, report = newton_step(pb4u_cpp.Newton(rest, faces), frame, dt, CONVERGED)
    model = pb4u_cpp.Energy(rest, faces)
    e = energy(model, frame, x_gnn, dt, TRAINING)
    e_star = energy(model, frame, x_star, dt, TRAINING)
    e_zero = energy(model, frame, frame.x_t + frame.v_t, dt, TRAINING)
    return {"gap": relative_gap(e, e_star, e_zero), "E": e, "E_star": e_star, "E_zero": e_zero,
            "newton_iterations": int(report["iterations"]), "newton_converged": bool(report["converged"]),
            "gnn_ms": ms}
