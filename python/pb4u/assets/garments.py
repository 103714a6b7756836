"""Garments fitted on the mannequin. Each garment is a closed shell around part of the body
(an offset of its primitives) cut open along the zero set of a cut field (neck, hem, cuffs), so
every resolution of a garment is cut from the same surface."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from pb4u.assets import mannequin as mq
from pb4u.assets.meshing import cut, edge_length_for, largest_component, mesh_implicit, quality, remesh
from pb4u.assets.sdf import RoundCone, smooth_union


@dataclass(frozen=True)
class GarmentSpec:
    name: str
    shell: Callable[[np.ndarray], np.ndarray]   # signed distance of the closed shell
    cut_field: Callable[[np.ndarray], np.ndarray]  # keep where < 0
    bounds: tuple[np.ndarray, np.ndarray]


def _sleeve_cut(p: np.ndarray, side: float, length: float) -> np.ndarray:
    """Positive beyond the cuff plane, `length` metres down the arm, near the arm only."""
    k = "l" if side > 0 else "r"
    shoulder = mq.joint(f"shoulder_{k}").astype(np.float64)
    direction = mq.ARM_DIRECTION * np.array([side, 1.0, 1.0])
    along = (p - shoulder) @ direction
    radial = np.linalg.norm((p - shoulder) - along[:, None] * direction, axis=1)
    return np.minimum(along - length, 0.14 - radial)


def _upper_body_shell(offset: float, sleeve: float):
    """Torso, shoulders, neck collar and arms down to `sleeve` metres from the shoulder."""
    def shell(p: np.ndarray) -> np.ndarray:
        parts = mq.torso_parts() + [RoundCone((0.0, 1.36, -0.01), (0.0, 1.52, -0.01), 0.068, 0.062)]
        for side in (1.0, -1.0):
            parts += mq.shoulder_parts(side)
            if sleeve > 0.0:
                k = "l" if side > 0 else "r"
                start = mq.joint(f"shoulder_{k}")
                end = start + (sleeve + 0.05) * mq.ARM_DIRECTION * np.array([side, 1, 1], np.float32)
                parts.append(RoundCone(tuple(start), tuple(end), 0.062, 0.05 if sleeve < 0.3 else 0.036))
        # a looser fit lower down, so the hem hangs rather than clings
        flare = np.clip((1.15 - p[:, 1]) / 0.3, 0.0, 1.0) * 0.012
        return smooth_union([part.distance(p) for part in parts], k=0.04) - offset - flare
    return shell


def _upper_body_cut(hem: float, neck: float, sleeve: float):
    def field(p: np.ndarray) -> np.ndarray:
        fields = [hem - p[:, 1], p[:, 1] - neck]
        if sleeve > 0.0:
            fields += [_sleeve_cut(p, side, sleeve) for side in (1.0, -1.0)]
        else:  # sleeveless: open armholes with a plane through each shoulder, facing out
            for side in (1.0, -1.0):
                fields.append(np.minimum(side * p[:, 0] - 0.20, 0.3 - np.abs(p[:, 1] - 1.3)))
        return np.max(np.stack(fields), axis=0)
    return field


_UPPER = (np.array([-0.62, 0.75, -0.22]), np.array([0.62, 1.58, 0.24]))

GARMENTS: dict[str, GarmentSpec] = {
    "tshirt": GarmentSpec("tshirt", _upper_body_shell(0.012, 0.16), _upper_body_cut(0.90, 1.475, 0.16), _UPPER),
    "longsleeve": GarmentSpec("longsleeve", _upper_body_shell(0.012, 0.52), _upper_body_cut(0.90, 1.475, 0.52),
                              _UPPER),
    "tanktop": GarmentSpec("tanktop", _upper_body_shell(0.010, 0.0), _upper_body_cut(0.92, 1.44, 0.0), _UPPER),
}


def garment_types() -> list[str]:
    return sorted(GARMENTS)


def _shell_mesh(spec: GarmentSpec, voxel: float = 0.006):
    return mesh_implicit(spec.shell, spec.bounds[0], spec.bounds[1], voxel)


def make_garment(kind: str, triangles: int, tolerance: float = 0.05, max_tries: int = 6):
    """Returns (vertices, faces, quality) of garment `kind` with `triangles` ±tolerance triangles."""
    if kind not in GARMENTS:
        raise ValueError(f"unknown garment type '{kind}'; choose one of {', '.join(garment_types())}")
    if triangles < 50:
        raise ValueError(f"a garment needs at least 50 triangles, not {triangles}")
    spec = GARMENTS[kind]
    shell_v, shell_f = _shell_mesh(spec)
    exact_v, exact_f = largest_component(*cut(shell_v, shell_f, spec.cut_field))
    area = quality(exact_v, exact_f)["area"]
    h = edge_length_for(area, triangles)
    for _ in range(max_tries):
        v, f = remesh(shell_v, shell_f, h)
        v, f = cut(v, f, spec.cut_field, snap=0.3 * h)
        v, f = largest_component(v, f)
        v, f = remesh(v, f, h, iterations=4)  # even out the triangles along the cut
        count = len(f)
        if abs(count - triangles) <= tolerance * triangles:
            break
        h *= float(np.sqrt(count / triangles))
    return v, f, quality(v, f)


def make_body(triangles: int = 30000, voxel: float = 0.005):
    """Returns (vertices, faces, quality) of the closed mannequin body."""
    lo, hi = mq.BODY_BOUNDS
    v, f = mesh_implicit(mq.body_distance, lo, hi, voxel)
    area = quality(v, f)["area"]
    v, f = remesh(v, f, edge_length_for(area, triangles), iterations=10)
    return v, f, quality(v, f)
