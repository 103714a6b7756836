"""The project's mannequin: a smooth closed 1.75 m body in A-pose, built from round cones and
ellipsoids, with a skeleton. Facing +z, left is +x, y up, feet at y = 0, metres."""
from __future__ import annotations

import numpy as np

from pb4u.assets.sdf import Ellipsoid, RoundCone, smooth_union

ARM_DIRECTION = np.array([np.sin(np.radians(45.0)), -np.cos(np.radians(45.0)), 0.0])  # A-pose, left arm

#: joint name -> (parent, position); right-side joints mirror the left ones in x.
_LEFT = {
    "shoulder": (0.175, 1.425, -0.01),
    "elbow": tuple(np.array((0.175, 1.425, -0.01)) + 0.29 * ARM_DIRECTION),
    "wrist": tuple(np.array((0.175, 1.425, -0.01)) + 0.55 * ARM_DIRECTION),
    "hip": (0.09, 0.93, 0.0),
    "knee": (0.10, 0.50, 0.01),
    "ankle": (0.10, 0.08, -0.01),
}
JOINTS: dict[str, tuple[str | None, tuple[float, float, float]]] = {
    "pelvis": (None, (0.0, 0.95, 0.0)),
    "spine": ("pelvis", (0.0, 1.10, 0.0)),
    "chest": ("spine", (0.0, 1.28, 0.0)),
    "neck": ("chest", (0.0, 1.47, -0.01)),
    "head": ("neck", (0.0, 1.60, 0.0)),
}
for _side, _sign in (("l", 1.0), ("r", -1.0)):
    for _name, _parent in (("shoulder", "chest"), ("elbow", "shoulder"), ("wrist", "elbow"),
                           ("hip", "pelvis"), ("knee", "hip"), ("ankle", "knee")):
        _x, _y, _z = _LEFT[_name]
        _p = _parent if _parent in ("chest", "pelvis") else f"{_parent}_{_side}"
        JOINTS[f"{_name}_{_side}"] = (_p, (_sign * float(_x), float(_y), float(_z)))


def joint(name: str) -> np.ndarray:
    return np.asarray(JOINTS[name][1], np.float32)


def _mirror(p):
    return (-p[0], p[1], p[2])


def torso_parts() -> list:
    """Chest, abdomen and hips, shared with the garments that cover the torso."""
    return [Ellipsoid((0.0, 1.29, 0.0), (0.155, 0.16, 0.105)),
            Ellipsoid((0.0, 1.10, 0.0), (0.135, 0.16, 0.095)),
            Ellipsoid((0.0, 0.95, -0.005), (0.165, 0.11, 0.11))]


def shoulder_parts(side: float) -> list:
    s = lambda p: p if side > 0 else _mirror(p)  # noqa: E731
    return [RoundCone(s((0.06, 1.41, -0.01)), s(tuple(joint("shoulder_l"))), 0.065, 0.052)]


def arm_parts(side: float) -> list:
    k = "l" if side > 0 else "r"
    hand_tip = joint(f"wrist_{k}") + 0.17 * ARM_DIRECTION * np.array([side, 1.0, 1.0])
    return [RoundCone(tuple(joint(f"shoulder_{k}")), tuple(joint(f"elbow_{k}")), 0.050, 0.039),
            RoundCone(tuple(joint(f"elbow_{k}")), tuple(joint(f"wrist_{k}")), 0.038, 0.027),
            RoundCone(tuple(joint(f"wrist_{k}")), tuple(hand_tip), 0.026, 0.018)]


def leg_parts(side: float) -> list:
    k = "l" if side > 0 else "r"
    ankle = joint(f"ankle_{k}")
    toe = ankle + np.array([0.0, -0.04, 0.15], np.float32)
    return [RoundCone(tuple(joint(f"hip_{k}")), tuple(joint(f"knee_{k}")), 0.085, 0.052),
            RoundCone(tuple(joint(f"knee_{k}")), tuple(ankle), 0.050, 0.034),
            RoundCone(tuple(ankle + np.array([0, 0, -0.03], np.float32)), tuple(toe), 0.036, 0.028)]


def body_parts() -> list:
    parts = torso_parts()
    parts += [RoundCone((0.0, 1.38, -0.01), (0.0, 1.56, -0.005), 0.058, 0.052),
              Ellipsoid((0.0, 1.625, 0.01), (0.080, 0.105, 0.095))]
    for side in (1.0, -1.0):
        parts += shoulder_parts(side) + arm_parts(side) + leg_parts(side)
    return parts


def body_distance(p: np.ndarray) -> np.ndarray:
    """Signed distance (approximate, metres) to the mannequin's skin; negative inside."""
    return smooth_union([part.distance(p) for part in body_parts()], k=0.035)


BODY_BOUNDS = (np.array([-0.72, -0.02, -0.2]), np.array([0.72, 1.76, 0.26]))


def make_body(triangles: int = 27000, voxel: float = 0.005):
    """Returns (vertices, faces, quality) of the closed mannequin body, remeshed isotropically to
    about `triangles` triangles."""
    from pb4u.assets.meshing import edge_length_for, mesh_implicit, quality, remesh

    lo, hi = BODY_BOUNDS
    v, f = mesh_implicit(body_distance, lo, hi, voxel)
    v, f = remesh(v, f, edge_length_for(quality(v, f)["area"], triangles), iterations=10)
    return v, f, quality(v, f)
