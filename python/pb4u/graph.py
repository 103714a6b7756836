"""The static graph of one garment at one resolution, in torch: topology from pb4u_cpp, rest
geometry for the features and the losses, and the resolution-aware propagation depth."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

import pb4u_cpp

THICKNESS = 4.7e-4  # m, membrane thickness of the StVK energy (SNUG/HOOD)
BEND_FADE_AREA = 0.25  # a face's bending fades out below this share of its rest area (cpp/physics/elements.hpp)


def propagation_steps(mean_edge_length: float, k_base: int, l_base: float) -> int:
    """K = max(1, floor(D / L̄)) with D = K_base · L_base: the same physical distance at any resolution."""
    if mean_edge_length <= 0.0:
        raise ValueError("the mean edge length must be positive")
    return max(1, int(math.floor(k_base * l_base / mean_edge_length + 1e-9)))


@dataclass
class GarmentGraph:
    """Everything about a garment that does not change while it moves. Shapes: V vertices,
    F faces, E undirected edges, H hinges; directed edges number 2E."""
    rest: torch.Tensor            # (V×3) rest positions, m
    faces: torch.Tensor           # (F×3) long
    edges: torch.Tensor           # (E×2) long, lower index first
    senders: torch.Tensor         # (2E) long, directed edges grouped by receiver
    receivers: torch.Tensor       # (2E) long
    hinges: torch.Tensor          # (H×4) long: v0, v1 shared edge as in face f0, v2 in f0, v3 in f1
    hinge_faces: torch.Tensor     # (H×2) long
    face_areas: torch.Tensor      # (F) rest areas, m²
    dm_inverse: torch.Tensor      # (F×2×2) inverse rest shape matrices in each triangle's own frame
    hinge_rest_angle: torch.Tensor  # (H) rest dihedral angles, radians
    hinge_weight: torch.Tensor    # (H) |e|² / (4 (A0 + A1)) at rest
    hinge_fade: torch.Tensor      # (H×2) per face, 1/|n|² of its normal at BEND_FADE_AREA of its rest area (0: no area)
    vertex_area: torch.Tensor     # (V) a third of the incident faces' rest area, m² (mass = density · area)
    vertex_edge_length: torch.Tensor  # (V) mean rest length of the incident edges, m
    mean_edge_length: float       # m
    piece: torch.Tensor | None = None   # (V) long: the connected piece of each vertex, numbered from 0
    num_pieces: int = 1

    @property
    def num_vertices(self) -> int:
        return int(self.rest.shape[0])

    def to(self, dtype: torch.dtype) -> "GarmentGraph":
        return GarmentGraph(**{k: (v.to(dtype) if isinstance(v, torch.Tensor) and v.is_floating_point() else v)
                               for k, v in self.__dict__.items()})

    @staticmethod
    def build(rest_vertices: np.ndarray, faces: np.ndarray, dtype: torch.dtype = torch.float32) -> "GarmentGraph":
        rest64 = np.asarray(rest_vertices, np.float64)
        faces = np.asarray(faces, np.int32)
        topo = pb4u_cpp.build_topology(len(rest64), faces)
        geo = pb4u_cpp.rest_geometry(rest64.astype(np.float32), topo, 1.0)
        f = torch.as_tensor(np.array(faces), dtype=torch.long)
        x = torch.as_tensor(rest64)
        areas, dm_inv = _rest_shape(x, f)
        hinges = torch.as_tensor(np.array(topo.hinges), dtype=torch.long)
        hinge_faces = torch.as_tensor(np.array(topo.hinge_faces), dtype=torch.long)
        angle = dihedral_angles(x, hinges)
        e_len2 = (x[hinges[:, 1]] - x[hinges[:, 0]]).pow(2).sum(-1)
        pair_area = areas[hinge_faces].sum(-1)
        weight = torch.where(pair_area > 0, e_len2 / (4.0 * pair_area.clamp_min(1e-30)), torch.zeros_like(pair_area))
        fade = 1.0 / (BEND_FADE_AREA ** 2 * hinge_normals_squared(x, hinges))
        fade = torch.where(torch.isfinite(fade), fade, torch.zeros_like(fade))
        vertex_area = torch.zeros(len(rest64), dtype=torch.float64).index_add_(0, f.reshape(-1), areas.repeat_interleave(3) / 3.0)
        graph = GarmentGraph(
            rest=x, faces=f, edges=torch.as_tensor(np.array(topo.edges), dtype=torch.long),
            senders=torch.as_tensor(np.array(topo.senders), dtype=torch.long),
            receivers=torch.as_tensor(np.array(topo.receivers), dtype=torch.long),
            hinges=hinges, hinge_faces=hinge_faces, face_areas=areas, dm_inverse=dm_inv,
            hinge_rest_angle=angle, hinge_weight=weight, hinge_fade=fade, vertex_area=vertex_area,
            vertex_edge_length=torch.as_tensor(np.array(geo.vertex_edge_lengths), dtype=torch.float64),
            mean_edge_length=float(geo.mean_edge_length))
        graph.piece, graph.num_pieces = connected_pieces(len(rest64), np.array(topo.edges))
        return graph.to(dtype)


def connected_pieces(num_vertices: int, edges: np.ndarray) -> tuple[torch.Tensor, int]:
    """(V) long label of each vertex's connected piece over the mesh edges (E×2), numbered 0.. in
    order of each piece's lowest vertex, and the number of pieces (an isolated vertex is a piece)."""
    label = np.arange(num_vertices)
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    while edges.size:   # the smallest label of each piece spreads along its edges, with pointer jumping
        low = np.minimum(label[edges[:, 0]], label[edges[:, 1]])
        before = label.copy()
        np.minimum.at(label, edges[:, 0], low)
        np.minimum.at(label, edges[:, 1], low)
        label = label[label]
        if np.array_equal(label, before):
            break
    roots, piece = np.unique(label, return_inverse=True)
    return torch.as_tensor(piece, dtype=torch.long), int(len(roots))


def _rest_shape(x: torch.Tensor, faces: torch.Tensor):
    """Rest areas (F) and inverse 2×2 shape matrices (F×2×2) in each triangle's orthonormal frame;
    a degenerate triangle gets zero area and a zero inverse, so it carries no energy."""
    a, b, c = x[faces[:, 0]], x[faces[:, 1]], x[faces[:, 2]]
    u, w = b - a, c - a
    cross = torch.cross(u, w, dim=-1)
    double_area = cross.norm(dim=-1)
    lu = u.norm(dim=-1)
    ok = (double_area > 1e-12 * lu.pow(2).clamp_min(1e-30)) & (lu > 0)
    e1 = u / lu.clamp_min(1e-30)[:, None]
    n = cross / double_area.clamp_min(1e-30)[:, None]
    e2 = torch.cross(n, e1, dim=-1)
    dm = torch.stack([torch.stack([lu, (w * e1).sum(-1)], -1),
                      torch.stack([torch.zeros_like(lu), (w * e2).sum(-1)], -1)], -2)  # (F×2×2) columns: edges
    dm_safe = torch.where(ok[:, None, None], dm, torch.eye(2, dtype=x.dtype).expand_as(dm))
    inv = torch.where(ok[:, None, None], torch.linalg.inv(dm_safe), torch.zeros_like(dm))
    return torch.where(ok, 0.5 * double_area, torch.zeros_like(double_area)), inv


def hinge_normals_squared(x: torch.Tensor, hinges: torch.Tensor) -> torch.Tensor:
    """(H×2) |n0|², |n1|² of each hinge's faces, n0 = e × (x2 − x0), n1 = (x3 − x0) × e, e = x1 − x0."""
    x0, x1, x2, x3 = (x[hinges[:, i]] for i in range(4))
    e = x1 - x0
    n0 = torch.cross(e, x2 - x0, dim=-1)
    n1 = torch.cross(x3 - x0, e, dim=-1)
    return torch.stack([n0.pow(2).sum(-1), n1.pow(2).sum(-1)], dim=-1)


def dihedral_angles(x: torch.Tensor, hinges: torch.Tensor) -> torch.Tensor:
    """(H) signed dihedral angles θ = atan2((n0×n1)·ê, n0·n1) of hinges (v0, v1, v2, v3); zero for
    a hinge with a degenerate face (with zero gradient, never NaN)."""
    x0, x1, x2, x3 = (x[hinges[:, i]] for i in range(4))
    e = x1 - x0
    n0 = torch.cross(e, x2 - x0, dim=-1)   # face f0 = (v0, v1, v2)
    n1 = torch.cross(x3 - x0, e, dim=-1)   # face f1 = (v1, v0, v3), wound the same way
    e_hat = e / e.norm(dim=-1, keepdim=True).clamp_min(1e-30)
    sin = (torch.cross(n0, n1, dim=-1) * e_hat).sum(-1)
    cos = (n0 * n1).sum(-1)
    bad = (sin * sin + cos * cos) <= 1e-40
    return torch.atan2(torch.where(bad, torch.zeros_like(sin), sin), torch.where(bad, torch.ones_like(cos), cos))
