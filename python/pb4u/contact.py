"""Body contact for the features and the losses, from pb4u_cpp's exact nearest-point queries
(the same code the C++ engine uses). Queries carry no gradient."""
from __future__ import annotations

import numpy as np
import torch

import pb4u_cpp
from pb4u.physics import Contact


def body_contact(query: pb4u_cpp.BodyQuery, points: torch.Tensor | np.ndarray, radius: float,
                 body_faces: np.ndarray | None = None, body_now: np.ndarray | None = None,
                 body_next: np.ndarray | None = None, dtype: torch.dtype = torch.float32) -> Contact:
    """Nearest body points of (V×3) points within `radius`. With the body's vertices now and at
    the next frame, also the displacement of each nearest point over the frame (same triangle and
    barycentric coordinates)."""
    p = points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else np.asarray(points)
    near = query.closest(np.ascontiguousarray(p, np.float32), radius)
    active = near["face"] >= 0
    motion = None
    if body_now is not None and body_next is not None and body_faces is not None:
        face = np.where(active, near["face"], 0)
        corners = np.asarray(body_faces)[face]                                  # (V×3)
        delta = (np.asarray(body_next) - np.asarray(body_now))[corners]         # (V×3×3)
        moved = np.einsum("vc,vcd->vd", near["barycentric"], delta) * active[:, None]
        motion = torch.as_tensor(moved, dtype=dtype)
    return Contact(point=torch.as_tensor(near["point"], dtype=dtype), normal=torch.as_tensor(near["normal"], dtype=dtype),
                   active=torch.as_tensor(active), body_motion=motion)


def body_points(query_points: np.ndarray, faces: np.ndarray, barycentric: np.ndarray, body: np.ndarray) -> np.ndarray:
    """Positions on a body (its vertices `body`) of points given by triangle and barycentric coordinates."""
    return np.einsum("vc,vcd->vd", barycentric, np.asarray(body)[np.asarray(faces)])
