"""Topology and rest geometry through pb4u_cpp, checked against independent numpy computations."""
from __future__ import annotations

import numpy as np
import pytest

import pb4u_cpp
from test_mesh import grid


def test_edges_csr_and_hinges_agree_with_numpy():
    vertices, faces = grid(6, 0.6)
    topo = pb4u_cpp.build_topology(len(vertices), faces)
    sides = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    unique, counts = np.unique(sides, axis=0, return_counts=True)
    np.testing.assert_array_equal(topo.edges, unique)
    np.testing.assert_array_equal(topo.edge_face_count, counts)
    assert topo.num_hinges == int((counts == 2).sum())
    degree = np.bincount(unique.ravel(), minlength=len(vertices))
    np.testing.assert_array_equal(np.diff(topo.receiver_offsets), degree)
    np.testing.assert_array_equal(np.sort(topo.edges[topo.directed_edge], axis=1),
                                  np.sort(np.stack([topo.senders, topo.receivers], 1), axis=1))
    assert len(topo.boundary_loops) == 1 and len(topo.boundary_loops[0]) == 24


def test_rest_geometry_matches_numpy():
    rng = np.random.default_rng(0)
    vertices, faces = grid(8, 0.5)
    vertices = vertices + rng.normal(scale=0.005, size=vertices.shape).astype(np.float32)
    topo = pb4u_cpp.build_topology(len(vertices), faces)
    rest = pb4u_cpp.rest_geometry(vertices, topo, area_density=0.3)
    v = vertices.astype(np.float64)
    cross = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    areas = 0.5 * np.linalg.norm(cross, axis=1)
    np.testing.assert_allclose(rest.face_areas, areas, rtol=1e-5)
    masses = np.zeros(len(v))
    np.add.at(masses, faces.ravel(), np.repeat(0.3 * areas / 3.0, 3))
    np.testing.assert_allclose(rest.vertex_masses, masses, rtol=1e-5)
    lengths = np.linalg.norm(v[topo.edges[:, 1]] - v[topo.edges[:, 0]], axis=1)
    np.testing.assert_allclose(rest.edge_lengths, lengths, rtol=1e-5)
    assert rest.mean_edge_length == pytest.approx(lengths.mean(), rel=1e-6)
    sums = np.bincount(topo.edges.ravel(), weights=np.repeat(lengths, 2), minlength=len(v))
    np.testing.assert_allclose(rest.vertex_edge_lengths, sums / np.bincount(topo.edges.ravel()), rtol=1e-5)
    normals = np.zeros_like(v)
    for c in range(3):
        np.add.at(normals, faces[:, c], cross)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    np.testing.assert_allclose(rest.vertex_normals, normals, atol=1e-5)


def test_non_manifold_and_winding_are_reported():
    topo = pb4u_cpp.build_topology(5, np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]]))
    assert len(topo.non_manifold_edges) == 1
    assert pb4u_cpp.build_topology(4, np.array([[0, 1, 2], [0, 3, 2]])).inconsistent_winding_edges == 1


def test_makehuman_jacket_winding(shared_data):
    mesh = pb4u_cpp.load_mesh(shared_data / "makehuman" / "female_jacket_longsleeve.obj")
    topo = pb4u_cpp.build_topology(mesh)
    assert topo.inconsistent_winding_edges > 0  # the data README says its winding is inconsistent
    assert not topo.non_manifold_edges


def test_threads_setting():
    before = pb4u_cpp.num_threads()
    pb4u_cpp.set_num_threads(1)
    assert pb4u_cpp.num_threads() == 1
    with pytest.raises(pb4u_cpp.Error, match="at least 1"):
        pb4u_cpp.set_num_threads(0)
    pb4u_cpp.set_num_threads(before)
    assert isinstance(pb4u_cpp.has_openmp(), bool)
