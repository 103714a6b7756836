"""The six self-supervised physics terms: the incremental potential of one implicit-Euler step
(REFERENCE §3). Every term is in joules for one frame; pins are hard constraints applied by the
integrator, not a term.

    stretching  StVK membrane:   Σ_f A_f h (μ‖G‖² + ½λ tr(G)²),  G = ½(FᵀF − I)
    bending     dihedral angle:  Σ_e k_b |e|²/(4(A0+A1)) (θ − θ0)²/2
    gravity     external field:  −Σ_i m_i a_ext · (x_i − x_t,i)      (a_ext = gravity + wind)
    inertia                      Σ_i m_i ‖x_i − (x_t,i + v_t,i)‖² / (2 dt²)
    collision   body penalty:    w Σ_i max(ε − d_i, 0)³,  d_i signed distance to the body at t+1
    friction    contact slip:    μ_f Σ_{i in contact} m_i g ‖δ_T,i‖

The gravity term is measured from the frame's start (x_t): a constant offset of the usual Σ m g y,
so it is the same at any height and sums meaningfully over frames.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from pb4u.graph import THICKNESS, GarmentGraph, dihedral_angles, hinge_normals_squared
from pb4u import defaults

GRAVITY = 9.81
TERMS = ("stretching", "bending", "gravity", "inertia", "collision", "friction")


@dataclass
class Material:
    mu: float = 23600.0        # Pa
    lam: float = 44400.0       # Pa
    bending: float = 3.96e-5   # N·m
    density: float = 0.20022   # kg/m²

    def to_cpp(self):
        """The same material as a pb4u_cpp.Material."""
        import pb4u_cpp
        out = pb4u_cpp.Material()
        out.mu, out.lambda_, out.bending, out.density = self.mu, self.lam, self.bending, self.density
        return out


@dataclass
class Contact:
    """Body contact of each garment vertex, found without gradients (pb4u_cpp.BodyQuery)."""
    point: torch.Tensor        # (V×3) nearest body point, at the time the loss is evaluated
    normal: torch.Tensor       # (V×3) outward unit normal there
    active: torch.Tensor       # (V) bool: a body point was found within the radius
    body_motion: torch.Tensor | None = None  # (V×3) displacement of that body point over the frame


@dataclass
class LossConfig:
    collision_weight: float = defaults.TRAINING_COLLISION_WEIGHT
    collision_epsilon: float = defaults.COLLISION_EPSILON   # m
    friction: float = defaults.FRICTION   # Coulomb coefficient; 0: no friction term
    friction_radius: float = 5e-3     # m: vertices closer than this to the body at t are in contact
    slip_smoothing: float = 1e-6      # m: ‖δ_T‖ is smoothed as sqrt(δ² + s²) − s
    terms: tuple[str, ...] = field(default_factory=lambda: TERMS)


EVALUATION = LossConfig(collision_weight=1.0, collision_epsilon=1e-3)  # HOOD's evaluation convention


def masses(graph: GarmentGraph, material: Material) -> torch.Tensor:
    """(V) lumped vertex masses, kg."""
    return material.density * graph.vertex_area


def stretching_energy(x: torch.Tensor, graph: GarmentGraph, material: Material) -> torch.Tensor:
    f = graph.faces
    ds = torch.stack([x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]]], -1)   # (F×3×2)
    deformation = ds @ graph.dm_inverse                                          # (F×3×2)
    green = 0.5 * (deformation.transpose(-1, -2) @ deformation - torch.eye(2, dtype=x.dtype))
    trace = green.diagonal(dim1=-2, dim2=-1).sum(-1)
    psi = material.mu * green.pow(2).sum((-1, -2)) + 0.5 * material.lam * trace.pow(2)
    return (graph.face_areas * THICKNESS * psi).sum()


def bending_energy(x: torch.Tensor, graph: GarmentGraph, material: Material) -> torch.Tensor:
    if graph.hinges.shape[0] == 0:
        return x.new_zeros(())
    delta = dihedral_angles(x, graph.hinges) - graph.hinge_rest_angle
    delta = torch.atan2(torch.sin(delta), torch.cos(delta))  # wrapped to (−π, π]
    return (material.bending * graph.hinge_weight * 0.5 * hinge_fade(x, graph) * delta.pow(2)).sum()


def hinge_fade(x: torch.Tensor, graph: GarmentGraph) -> torch.Tensor:
    """(H) the factor s(r0)·s(r1), r_f = |n_f|²·c_f, s(r) = 3r² − 2r³ below 1 and 1 above, by which a
    hinge's bending fades out as one of its faces collapses below BEND_FADE_AREA of its rest area:
    a face passing through zero area turns the dihedral angle by π at once, and without the fade the
    energy would jump there (the C++ energy's detail::hinge_fade)."""
    r = (hinge_normals_squared(x, graph.hinges) * graph.hinge_fade).clamp_max(1.0)
    s = r * r * (3.0 - 2.0 * r)
    return s[:, 0] * s[:, 1]


def gravity_energy(x: torch.Tensor, x_t: torch.Tensor, m: torch.Tensor, acceleration: torch.Tensor) -> torch.Tensor:
    return -(m[:, None] * (x - x_t) * acceleration).sum()


def inertia_energy(x: torch.Tensor, x_t: torch.Tensor, v_t: torch.Tensor, m: torch.Tensor, dt: float) -> torch.Tensor:
    return (m[:, None] * (x - (x_t + v_t)).pow(2)).sum() / (2.0 * dt * dt)


def signed_distance(x: torch.Tensor, contact: Contact) -> torch.Tensor:
    """(V) distance along the body normal at the nearest point: exact at the query positions,
    differentiable (linear) around them."""
    return ((x - contact.point) * contact.normal).sum(-1)


def collision_energy(x: torch.Tensor, contact: Contact | None, config: LossConfig) -> torch.Tensor:
    if contact is None:
        return x.new_zeros(())
    depth = (config.collision_epsilon - signed_distance(x, contact)).clamp_min(0.0)
    return config.collision_weight * (depth.pow(3) * contact.active).sum()


def friction_energy(x: torch.Tensor, x_t: torch.Tensor, m: torch.Tensor, contact_t: Contact | None,
                    config: LossConfig) -> torch.Tensor:
    if contact_t is None or config.friction <= 0.0 or contact_t.body_motion is None:
        return x.new_zeros(())
    in_contact = contact_t.active & (signed_distance(x_t, contact_t) < config.friction_radius)
    slip = x - (x_t + contact_t.body_motion)
    tangential = slip - (slip * contact_t.normal).sum(-1, keepdim=True) * contact_t.normal
    s = config.slip_smoothing
    magnitude = torch.sqrt(tangential.pow(2).sum(-1) + s * s) - s
    return config.friction * GRAVITY * (m * magnitude * in_contact).sum()


def energy_terms(x_next: torch.Tensor, x_t: torch.Tensor, v_t: torch.Tensor, graph: GarmentGraph,
                 material: Material, dt: float, acceleration: torch.Tensor, config: LossConfig = LossConfig(),
                 contact_next: Contact | None = None, contact_t: Contact | None = None) -> dict[str, torch.Tensor]:
    """Each term of the incremental potential at candidate positions x_next (V×3), joules.
    `acceleration` is gravity plus wind, m/s² (3); `contact_next` is the body contact at t+1,
    `contact_t` at t with the body's motion over the frame (for friction)."""
    m = masses(graph, material)
    values = {
        "stretching": lambda: stretching_energy(x_next, graph, material),
        "bending": lambda: bending_energy(x_next, graph, material),
        "gravity": lambda: gravity_energy(x_next, x_t, m, acceleration),
        "inertia": lambda: inertia_energy(x_next, x_t, v_t, m, dt),
        "collision": lambda: collision_energy(x_next, contact_next, config),
        "friction": lambda: friction_energy(x_next, x_t, m, contact_t, config),
    }
    return {name: values[name]() for name in config.terms}


def total(terms: dict[str, torch.Tensor]) -> torch.Tensor:
    """The plain sum of the terms."""
    return torch.stack(list(terms.values())).sum()
