"""Garments fitted on the mannequin. Each garment is a closed shell around part of the body
(an offset of its primitives) cut open along the zero set of a cut field (neck, hem, cuffs), so
every resolution of a garment is cut from the same surface."""
from __future__ import annotations

import functools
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


def _upper_body_cut(hem: float, neck: float, sleeve: float, neck_radius: float = 0.0):
    """Keep-below-zero field: hem plane, neckline (a plane, or with `neck_radius` a scoop: the plane
    only near the neck's axis), cuffs `sleeve` metres down the arms, or armholes when sleeve = 0."""
    def field(p: np.ndarray) -> np.ndarray:
        neck_field = p[:, 1] - neck
        if neck_radius > 0.0:
            radial = np.hypot(p[:, 0], p[:, 2] + 0.01)
            neck_field = np.minimum(neck_field, neck_radius - radial)
        fields = [hem - p[:, 1], neck_field]
        if sleeve > 0.0:
            fields += [_sleeve_cut(p, side, sleeve) for side in (1.0, -1.0)]
        else:  # armholes: everything beside the shoulder strap, above the armpit
            fields += [np.minimum(side * p[:, 0] - 0.19, p[:, 1] - 1.13) for side in (1.0, -1.0)]
        return np.max(np.stack(fields), axis=0)
    return field


_UPPER = (np.array([-0.62, 0.75, -0.22]), np.array([0.62, 1.58, 0.24]))
_DEPTH_RATIO = 0.78  # front-to-back over side-to-side radius of the skirt cones


def _skirt_cone(top: float, bottom: float, r_top: float, r_bottom: float):
    """A flared cone, elliptical in cross-section, from the waist down (signed distance)."""
    cone = RoundCone((0.0, top, 0.0), (0.0, bottom, 0.0), r_top, r_bottom)
    scale = np.array([1.0, 1.0, 1.0 / _DEPTH_RATIO])
    return lambda p: cone.distance(p * scale) * _DEPTH_RATIO


def _skirt_shell(offset: float, hem: float):
    cone = _skirt_cone(1.06, hem - 0.1, 0.175, 0.36 if hem < 0.4 else 0.28)
    hips = mq.torso_parts()[2]
    def shell(p: np.ndarray) -> np.ndarray:
        return smooth_union([hips.distance(p) - offset, cone(p) - offset], k=0.05)
    return shell


def _band_cut(low: float, high: float):
    return lambda p: np.maximum(low - p[:, 1], p[:, 1] - high)


def _dress_shell(offset: float, hem: float):
    upper = _upper_body_shell(offset, 0.0)
    skirt = _skirt_shell(offset, hem)
    return lambda p: smooth_union([upper(p), skirt(p)], k=0.05)


def _open_front(cut):
    """Adds a front opening 3 cm wide down the middle of the chest (an open cardigan)."""
    return lambda p: np.maximum(cut(p), np.minimum(0.015 - np.abs(p[:, 0]), p[:, 2]))

GARMENTS: dict[str, GarmentSpec] = {
    "tshirt": GarmentSpec("tshirt", _upper_body_shell(0.012, 0.16), _upper_body_cut(0.90, 1.475, 0.16), _UPPER),
    "longsleeve": GarmentSpec("longsleeve", _upper_body_shell(0.012, 0.52), _upper_body_cut(0.90, 1.475, 0.52),
                              _UPPER),
    "tanktop": GarmentSpec("tanktop", _upper_body_shell(0.010, 0.0), _upper_body_cut(0.92, 1.36, 0.0, 0.11), _UPPER),
    "skirt": GarmentSpec("skirt", _skirt_shell(0.012, 0.30), _band_cut(0.30, 1.0),
                         (np.array([-0.5, 0.1, -0.4]), np.array([0.5, 1.15, 0.4]))),
    # held out of training: a knee-length sleeveless dress and an open-front cardigan
    "dress": GarmentSpec("dress", _dress_shell(0.011, 0.50), _upper_body_cut(0.50, 1.36, 0.0, 0.11),
                         (np.array([-0.62, 0.3, -0.4]), np.array([0.62, 1.58, 0.4]))),
    "cardigan": GarmentSpec("cardigan", _upper_body_shell(0.016, 0.52), _open_front(_upper_body_cut(0.86, 1.475, 0.52)),
                            _UPPER),
}

#: garment types used for training; the others are held out to test unseen garment types
TRAINING_TYPES = ("tshirt", "tanktop", "longsleeve", "skirt")
HELD_OUT_TYPES = ("dress", "cardigan")

#: the paper's resolution levels, in triangles
LEVELS = {1: 11000, 2: 18000, 3: 25000, 4: 38000}


def garment_types() -> list[str]:
    return sorted(GARMENTS)


@functools.lru_cache(maxsize=8)
def _shell_mesh(kind: str, voxel: float = 0.005):
    """The closed shell of a garment type, meshed once per process."""
    spec = GARMENTS[kind]
    return mesh_implicit(spec.shell, spec.bounds[0], spec.bounds[1], voxel)


def make_garment(kind: str, triangles: int, tolerance: float = 0.02, max_tries: int = 6):
    """Returns (vertices, faces, quality) of garment `kind` with about `triangles` triangles (within
    `tolerance` when the edge-length adjustments get there, in practice always within 5%)."""
    if kind not in GARMENTS:
        raise ValueError(f"unknown garment type '{kind}'; choose one of {', '.join(garment_types())}")
    if triangles < 50:
        raise ValueError(f"a garment needs at least 50 triangles, not {triangles}")
    spec = GARMENTS[kind]
    shell_v, shell_f = _shell_mesh(kind)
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
