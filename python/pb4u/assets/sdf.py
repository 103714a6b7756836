"""Signed distance primitives and their smooth union, evaluated on numpy point arrays (N×3)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RoundCone:
    """Capsule whose radius goes linearly from r0 at a to r1 at b (metres)."""
    a: tuple[float, float, float]
    b: tuple[float, float, float]
    r0: float
    r1: float

    def distance(self, p: np.ndarray) -> np.ndarray:
        a, b = np.asarray(self.a, np.float32), np.asarray(self.b, np.float32)
        ab = b - a
        t = np.clip(((p - a) @ ab) / float(ab @ ab), 0.0, 1.0)
        closest = a + t[:, None] * ab
        return np.linalg.norm(p - closest, axis=1) - (self.r0 + t * (self.r1 - self.r0))


@dataclass(frozen=True)
class Ellipsoid:
    """Axis-aligned ellipsoid; distance is the usual first-order approximation."""
    centre: tuple[float, float, float]
    radii: tuple[float, float, float]

    def distance(self, p: np.ndarray) -> np.ndarray:
        r = np.asarray(self.radii, np.float32)
        q = (p - np.asarray(self.centre, np.float32)) / r
        k0 = np.linalg.norm(q, axis=1)
        k1 = np.linalg.norm(q / r, axis=1)
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def smooth_union(distances: list[np.ndarray], k: float) -> np.ndarray:
    """Polynomial smooth minimum of several distance fields (blend radius k, metres)."""
    d = distances[0]
    for other in distances[1:]:
        h = np.clip(0.5 + 0.5 * (other - d) / k, 0.0, 1.0)
        d = other * (1.0 - h) + d * h - k * h * (1.0 - h)
    return d
