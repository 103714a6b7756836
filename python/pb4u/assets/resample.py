"""Resampling any open garment mesh (a user's, or the MakeHuman garments) to a target triangle
count. MeshLab's isotropic explicit remeshing (pymeshlab) splits, collapses, flips and smooths
edges towards the target length, boundaries included, reprojecting onto the input surface; a few
passes of gpytoolbox's Botsch–Kobbelt remesher with the (now resampled) boundary held then remove
the slivers MeshLab can leave at creases."""
from __future__ import annotations

import numpy as np
import pymeshlab
import trimesh

from pb4u.assets.meshing import edge_length_for, quality, remesh


def consistent_winding(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces re-wound consistently across each connected piece (trimesh.repair.fix_winding)."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    trimesh.repair.fix_winding(mesh)
    return np.asarray(mesh.faces, np.int32)


def _meshlab_remesh(vertices: np.ndarray, faces: np.ndarray, edge_length: float):
    meshes = pymeshlab.MeshSet()
    meshes.add_mesh(pymeshlab.Mesh(vertices, faces))
    meshes.meshing_isotropic_explicit_remeshing(iterations=15, targetlen=pymeshlab.PureValue(edge_length),
                                                featuredeg=60.0, maxsurfdist=pymeshlab.PureValue(0.1 * edge_length))
    out = meshes.current_mesh()
    return out.vertex_matrix(), out.face_matrix().astype(np.int32)


def resample(vertices: np.ndarray, faces: np.ndarray, triangles: int, tolerance: float = 0.02, max_tries: int = 6):
    """Returns (vertices, faces, quality) of the same surface with about `triangles` triangles:
    within `tolerance` when `max_tries` adjustments of the edge length get there, and in practice
    always within 5%."""
    if triangles < 50:
        raise ValueError(f"a garment needs at least 50 triangles, not {triangles}")
    v0 = np.asarray(vertices, np.float64)
    f0 = consistent_winding(v0, np.asarray(faces, np.int32))
    h = edge_length_for(quality(v0, f0)["area"], triangles)
    for _ in range(max_tries):
        v, f = _meshlab_remesh(v0, f0, h)
        v, f = remesh(v, f, h, iterations=5)
        if abs(len(f) - triangles) <= tolerance * triangles:
            break
        h *= float(np.sqrt(len(f) / triangles))
    return v, f, quality(v, f)
