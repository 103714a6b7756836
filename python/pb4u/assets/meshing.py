"""From implicit surfaces to good triangle meshes: marching cubes (scikit-image), isotropic
remeshing to a target edge length (gpytoolbox's Botsch–Kobbelt remesher), exact cuts along the zero
set of a scalar field, and triangle-quality measures."""
from __future__ import annotations

from typing import Callable

import gpytoolbox
import numpy as np
from skimage.measure import marching_cubes

Field = Callable[[np.ndarray], np.ndarray]  # (N×3) points -> (N,) values


def mesh_implicit(distance: Field, lo: np.ndarray, hi: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangulates {distance = 0} inside the box [lo, hi] on a grid of `voxel` metres."""
    axes = [np.arange(lo[i], hi[i] + voxel, voxel, dtype=np.float32) for i in range(3)]
    grid = np.empty([len(a) for a in axes], np.float32)
    yz = np.stack(np.meshgrid(axes[1], axes[2], indexing="ij"), -1).reshape(-1, 2)
    for i, x in enumerate(axes[0]):  # one x-slab at a time keeps memory small
        points = np.column_stack([np.full(len(yz), x, np.float32), yz])
        grid[i] = distance(points).reshape(len(axes[1]), len(axes[2]))
    vertices, faces, _, _ = marching_cubes(grid, 0.0, spacing=(voxel,) * 3)
    vertices = vertices + lo.astype(np.float64)
    if signed_volume(vertices, faces) < 0.0:  # wind the closed surface counter-clockwise from outside
        faces = faces[:, ::-1]
    return vertices, np.ascontiguousarray(faces).astype(np.int32)


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed triangle mesh; negative when its triangles face inward."""
    p = np.asarray(vertices, np.float64)[faces]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def remesh(vertices: np.ndarray, faces: np.ndarray, edge_length: float, iterations: int = 10):
    """Isotropic remeshing to `edge_length`; boundary vertices stay where they are."""
    v, f = gpytoolbox.remesh_botsch(vertices.astype(np.float64), faces.astype(np.int32), iterations,
                                    edge_length, True)
    return v, f.astype(np.int32)


def _drop_unused(vertices: np.ndarray, faces: np.ndarray):
    used = np.unique(faces)
    remap = np.full(len(vertices), -1, np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces].astype(np.int32)


def cut(vertices: np.ndarray, faces: np.ndarray, field: Field, snap: float = 0.0):
    """Keeps the part of the mesh where field < 0, splitting triangles exactly along the zero set
    (linear interpolation on edges). Vertices within `snap` metres of the zero set are first moved
    onto it (along the field's gradient) so that the cut leaves no slivers."""
    v = np.asarray(vertices, np.float64).copy()
    s = field(v)
    if snap > 0.0:
        eps = 1e-6
        grad = np.stack([(field(v + eps * e) - s) / eps for e in np.eye(3)], axis=1)
        g2 = np.maximum((grad * grad).sum(1), 1e-12)
        near = np.abs(s) / np.sqrt(g2) < snap
        v[near] -= (s[near] / g2[near])[:, None] * grad[near]
        s = field(v)
        s[near] = 0.0
    inside = s < 0.0
    out_v = [v]
    out_f = []
    edge_point: dict[tuple[int, int], int] = {}
    count = len(v)

    def crossing(a: int, b: int) -> int:
        nonlocal count
        key = (min(a, b), max(a, b))
        if key not in edge_point:
            t = s[a] / (s[a] - s[b])
            out_v.append((v[a] + t * (v[b] - v[a]))[None])
            edge_point[key] = count
            count += 1
        return edge_point[key]

    corner = s[faces]
    kept = (corner <= 0.0).all(1) & (corner < 0.0).any(1)
    mixed = (corner < 0.0).any(1) & ~kept
    out_f.extend(faces[kept])
    for tri in faces[mixed]:
        neg = s[tri] < 0.0
        # rotate so that the corners are (first, second, third) with a lone one at position 0
        lone_negative = neg.sum() == 1
        for r in range(3):
            t = np.roll(tri, -r)
            st = s[t]
            if lone_negative and st[0] < 0.0:
                break
            if not lone_negative and st[0] >= 0.0:
                break
        a, b, c = (int(i) for i in t)
        sa, sb, sc = s[[a, b, c]]
        pb = b if sb == 0.0 else crossing(a, b)
        pc = c if sc == 0.0 else crossing(a, c)
        if lone_negative:  # keep the corner triangle at a
            out_f.append([a, pb, pc])
        else:  # a is outside: keep the quad b, c, pc, pb
            out_f.append([pb, b, c])
            out_f.append([pb, c, pc])
    vertices_out = np.concatenate(out_v)
    faces_out = np.asarray(out_f, np.int64).reshape(-1, 3)
    good = (faces_out[:, 0] != faces_out[:, 1]) & (faces_out[:, 1] != faces_out[:, 2]) & \
           (faces_out[:, 0] != faces_out[:, 2])
    return _drop_unused(vertices_out, faces_out[good])


def largest_component(vertices: np.ndarray, faces: np.ndarray):
    """Keeps the connected component with the most triangles (drops cut-off crumbs)."""
    face_labels = np.asarray(gpytoolbox.connected_components(faces, return_face_indices=True)[1])
    best = np.bincount(face_labels).argmax()
    return _drop_unused(vertices, faces[face_labels == best])


def triangle_angles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F×3) interior angles in degrees."""
    p = vertices[faces]
    angles = []
    for i in range(3):
        u = p[:, (i + 1) % 3] - p[:, i]
        w = p[:, (i + 2) % 3] - p[:, i]
        cos = (u * w).sum(1) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1), 1e-30)
        angles.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.stack(angles, 1)


def quality(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """Triangle count, area, minimum angle and the share of triangles with an angle under 20°."""
    angles = triangle_angles(vertices, faces).min(1)
    p = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    return {"triangles": int(len(faces)), "vertices": int(len(vertices)), "area": float(area),
            "min_angle": float(angles.min()), "share_under_20": float((angles < 20.0).mean())}


def edge_length_for(area: float, triangles: int) -> float:
    """Edge length of equilateral triangles that tile `area` with `triangles` triangles."""
    return float(np.sqrt(4.0 * area / (np.sqrt(3.0) * triangles)))
