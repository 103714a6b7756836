"""Input features of the network, defined once (the C++ engine computes the same, in the same
order). Shapes: V vertices, 2E directed mesh edges (sender → receiver), W world edges (garment
vertex → its nearest body point).

Parametrisations (ModelConfig.parametrisation):
  1  the original inputs: each vertex's absolute velocity x_t − x_{t−1}, and the body point's
     offset one frame on.
  2  Galilean-invariant inputs: velocities only relative to the garment's mean velocity, along the
     edges and relative to the body, so that a garment in uniform motion (30 frames of free fall
     reach 9.8 m/s) sees the same inputs as one at rest; plus log S_i and log m_i, so that the
     update scale and the vertex mass are observable.
  3  the inputs of 2 (the parametrisations differ in their output only: model.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from pb4u.graph import GarmentGraph
from pb4u.physics import Material

#: (name, width, z-scored) in order, parametrisation 1
NODE_FEATURES = (("velocity", 3, True),      # x_t − x_{t−1}, m per frame
                 ("normal", 3, True),        # unit vertex normal at x_t
                 ("acceleration", 3, True),  # gravity + wind, m/s²
                 ("dt", 1, True),            # s
                 ("material", 4, False),     # μ, λ, k_b, ρ mapped to [0, 1] in the trained ranges
                 ("friction", 1, False),     # Coulomb coefficient
                 ("pinned", 1, False))       # 1 for pinned vertices
EDGE_FEATURES = (("direction", 3, True),     # x_sr / |x_sr|, x_sr = x_s − x_r
                 ("rest_direction", 3, True),  # X_sr / |X_sr|
                 ("stretch", 1, True),       # |x_sr| / |X_sr|
                 ("dt", 1, True),
                 ("material", 3, False))     # μ, λ, k_b mapped to [0, 1]
WORLD_FEATURES = (("offset", 3, True),       # x_i − b_t, m
                  ("distance", 1, True),     # |x_i − b_t|
                  ("offset_next", 3, True),  # x_i − b_{t+1}: the body point one frame on
                  ("distance_next", 1, True),
                  ("dt", 1, True),
                  ("normal", 3, True))       # the body's outward normal at b_t


#: parametrisation 2: invariant to a uniform velocity of the whole scene
NODE_FEATURES_2 = (("relative_velocity", 3, True),  # v_i − v̄, v = x_t − x_{t−1}, v̄ its mean: m per frame
                   ("normal", 3, True),
                   ("acceleration", 3, True),
                   ("dt", 1, True),
                   ("material", 4, False),
                   ("friction", 1, False),
                   ("pinned", 1, False),
                   ("log_scale", 1, True),          # log S_i, the update scale in use
                   ("log_mass", 1, True))           # log m_i, kg
EDGE_FEATURES_2 = EDGE_FEATURES + (("strain_rate", 3, True),)  # (v_s − v_r) / |X_sr|, per frame
WORLD_FEATURES_2 = (("offset", 3, True),            # x_i − b_t
                    ("distance", 1, True),
                    ("offset_coast", 3, True),      # (x_i + v_i) − b_{t+1}: where coasting would put it
                    ("distance_coast", 1, True),
                    ("dt", 1, True),
                    ("normal", 3, True))

FEATURES = {1: (NODE_FEATURES, EDGE_FEATURES, WORLD_FEATURES), 2: (NODE_FEATURES_2, EDGE_FEATURES_2, WORLD_FEATURES_2),
            3: (NODE_FEATURES_2, EDGE_FEATURES_2, WORLD_FEATURES_2)}


def feature_specs(parametrisation: int):
    """(node, edge, world) feature specifications of a parametrisation."""
    if parametrisation not in FEATURES:
        raise ValueError(f"unknown parametrisation {parametrisation}; choose 1, 2 or 3")
    return FEATURES[parametrisation]


def width(spec) -> int:
    return sum(w for _, w, _ in spec)


#: the smallest std of a z-scored column in parametrisation 2, by name: columns that training may
#: hold constant (dt, gravity, one garment's scale) still map other values to a few units
STD_FLOORS = {"dt": 1e-2, "acceleration": 1.0, "log_scale": 0.1, "log_mass": 0.1}


def std_floors(spec) -> torch.Tensor:
    return torch.cat([torch.full((w,), STD_FLOORS.get(name, 1e-8), dtype=torch.float64) for name, w, _ in spec])


def normalized_mask(spec) -> torch.Tensor:
    return torch.cat([torch.full((w,), z, dtype=torch.bool) for _, w, z in spec])


#: training ranges of the material (REFERENCE §3): (low, high, log scale)
MATERIAL_RANGES = {"mu": (15909.0, 63636.0, True), "lam": (3535.0, 93334.0, False),
                   "bending": (6.37e-8, 1.314e-3, True), "density": (0.0434, 0.7, False)}


def material_values(material: Material) -> list[float]:
    """μ, λ, k_b, ρ mapped to [0, 1] inside their training ranges (log-uniform ones in log space)."""
    out = []
    for name, (lo, hi, log) in MATERIAL_RANGES.items():
        value = getattr(material, name)
        out.append((math.log(value) - math.log(lo)) / (math.log(hi) - math.log(lo)) if log else (value - lo) / (hi - lo))
    return out


@dataclass
class WorldEdges:
    """Body contact of the vertices that have a body point within the contact radius."""
    vertex: torch.Tensor        # (W) long, garment vertex of each world edge
    point: torch.Tensor         # (W×3) nearest body point at t
    point_next: torch.Tensor    # (W×3) the same body point at t+1
    normal: torch.Tensor        # (W×3)

    @staticmethod
    def empty(dtype=torch.float32) -> "WorldEdges":
        z = torch.zeros((0, 3), dtype=dtype)
        return WorldEdges(torch.zeros(0, dtype=torch.long), z, z, z)


def vertex_normals(x: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(V×3) area-weighted unit vertex normals (zero where undefined)."""
    n = torch.cross(x[faces[:, 1]] - x[faces[:, 0]], x[faces[:, 2]] - x[faces[:, 0]], dim=-1)
    acc = torch.zeros_like(x).index_add_(0, faces.reshape(-1), n.repeat_interleave(3, dim=0))
    length = acc.norm(dim=-1, keepdim=True)
    return torch.where(length > 0, acc / length.clamp_min(1e-30), torch.zeros_like(acc))


def node_features(graph: GarmentGraph, x_t, x_prev, dt: float, acceleration, material: Material, friction: float,
                  pinned: torch.Tensor, parametrisation: int = 1, scale: torch.Tensor | None = None) -> torch.Tensor:
    """`scale` (V×1): the update scale in use, needed by parametrisation 2."""
    v = x_t.shape[0]
    const = torch.tensor([dt, *material_values(material), friction], dtype=x_t.dtype).expand(v, 6)
    velocity = x_t - x_prev
    if parametrisation >= 2:
        velocity = velocity - velocity.double().mean(0, keepdim=True).to(x_t.dtype)  # mean summed in double
    columns = [velocity, vertex_normals(x_t, graph.faces), acceleration.to(x_t.dtype).expand(v, 3),
               const[:, :1], const[:, 1:5], const[:, 5:6], pinned.to(x_t.dtype)[:, None]]
    if parametrisation >= 2:
        mass = (material.density * graph.vertex_area).clamp_min(1e-30)
        columns += [scale.double().clamp_min(1e-30).log().to(x_t.dtype), mass.log().to(x_t.dtype)[:, None]]
    return torch.cat(columns, 1)


def edge_features(graph: GarmentGraph, x_t, dt: float, material: Material, x_prev=None,
                  parametrisation: int = 1) -> torch.Tensor:
    s, r = graph.senders, graph.receivers
    d = x_t[s] - x_t[r]
    rest = graph.rest[s] - graph.rest[r]
    length, rest_length = d.norm(dim=-1, keepdim=True), rest.norm(dim=-1, keepdim=True)
    safe_rest = rest_length.clamp_min(1e-12)
    mat = torch.tensor([dt, *material_values(material)[:3]], dtype=x_t.dtype).expand(d.shape[0], 4)
    columns = [d / length.clamp_min(1e-12), rest / safe_rest, length / safe_rest, mat]
    if parametrisation >= 2:
        velocity = x_t - x_prev
        columns.append((velocity[s] - velocity[r]) / safe_rest.to(x_t.dtype))
    return torch.cat(columns, 1)


def world_features(x_t, world: WorldEdges, dt: float, x_prev=None, parametrisation: int = 1) -> torch.Tensor:
    xi = x_t[world.vertex]
    now = xi - world.point
    if parametrisation >= 2:
        nxt = (xi + (xi - x_prev[world.vertex])) - world.point_next
    else:
        nxt = xi - world.point_next
    dt_col = torch.full((xi.shape[0], 1), dt, dtype=x_t.dtype)
    return torch.cat([now, now.norm(dim=-1, keepdim=True), nxt, nxt.norm(dim=-1, keepdim=True), dt_col, world.normal], 1)


#: the force feature's scale (ModelConfig.force_feature): linear below it, logarithmic above, m per frame
FORCE_SCALE = 1e-3


def force_feature(graph: GarmentGraph, x_t, x_prev, dt: float, material: Material, world: WorldEdges) -> torch.Tensor:
    """(V×3) where the garment's own forces at the inertial prediction x₀ = x_t + v_t would move each
    vertex in one frame, u = dt² f / m, squashed as a·asinh(u / a) (a = FORCE_SCALE): f is the
    membrane's and the hinges' force −∇(E_stretch + E_bend)(x₀) plus the body's collision force at
    t+1 (the solver's penalty, from the world edges). In equilibrium it is zero, which the edges'
    strains show only far below the noise the training adds; invariant to a uniform motion or
    offset of the scene. No gradient flows through it."""
    from pb4u import defaults
    from pb4u.physics import bending_energy, masses, stretching_energy
    dtype = x_t.dtype
    # in double precision about the garment's centre: float32 positions a few metres from the origin
    # would leave strain rounding of 1e-7, tens of µm of this feature on a stiff membrane
    x_t, x_prev = x_t.detach().double(), x_prev.detach().double()
    centre = x_t.mean(0)
    x0 = 2.0 * x_t - x_prev
    if graph.rest.dtype != torch.float64:   # callers that run it every frame pass the graph in double once
        graph = graph.to(torch.float64)
    with torch.enable_grad():
        y = (x0 - centre).requires_grad_(True)
        energy = stretching_energy(y, graph, material) + bending_energy(y, graph, material)
        (gradient,) = torch.autograd.grad(energy, y)
    force = -gradient
    if world.vertex.numel():
        n = world.normal.double()
        depth = (defaults.COLLISION_EPSILON - ((x0[world.vertex] - world.point_next.double()) * n).sum(-1)).clamp_min(0.0)
        push = (3.0 * defaults.SOLVER_COLLISION_WEIGHT) * depth.pow(2)[:, None] * n
        force = force.index_add(0, world.vertex, push)
    m = masses(graph, material).to(x0.dtype)[:, None]
    u = torch.where(m > 0, force * (dt * dt) / m.clamp_min(1e-30), torch.zeros_like(force))
    return (FORCE_SCALE * torch.asinh(u / FORCE_SCALE)).to(dtype)
