"""pb4u_cpp's meshes: numpy in and out, every format's reader, clear errors."""
from __future__ import annotations

import numpy as np
import pytest

import pb4u_cpp

MAKEHUMAN_COUNTS = {
    "female_body_generic": (13868, 27732), "male_body_generic": (13652, 27300),
    "female_tshirt": (1311, 2524), "female_leggings": (886, 1712), "female_shorts": (1320, 2524),
    "female_skirt": (395, 728), "female_croptop": (911, 1724), "female_jacket_longsleeve": (1810, 3464),
    "male_tshirt": (810, 1528), "male_longsleeve_shirt": (1250, 2408),
    "male_jacket_open_front": (1659, 3200), "male_pants": (886, 1712),
}


def grid(n: int = 4, size: float = 1.0):
    xs = np.linspace(0.0, size, n + 1, dtype=np.float32)
    x, z = np.meshgrid(xs, xs)
    vertices = np.stack([x.ravel(), np.zeros(x.size, np.float32), z.ravel()], axis=1)
    faces = []
    for i in range(n):
        for j in range(n):
            a = i * (n + 1) + j
            faces += [[a, a + n + 1, a + 1], [a + 1, a + n + 1, a + n + 2]]
    return vertices, np.asarray(faces, np.int32)


@pytest.mark.parametrize("name", sorted(MAKEHUMAN_COUNTS))
def test_makehuman_counts(shared_data, name):
    mesh = pb4u_cpp.load_mesh(shared_data / "makehuman" / f"{name}.obj")
    assert (mesh.num_vertices, mesh.num_faces) == MAKEHUMAN_COUNTS[name]
    assert mesh.vertices.dtype == np.float32 and mesh.vertices.shape == (mesh.num_vertices, 3)
    assert mesh.faces.dtype == np.int32 and mesh.faces.shape == (mesh.num_faces, 3)
    assert mesh.vertices.flags["C_CONTIGUOUS"] and mesh.faces.flags["C_CONTIGUOUS"]
    assert np.isfinite(mesh.vertices).all()


def test_cesiumman_glb(shared_data):
    mesh = pb4u_cpp.load_mesh(shared_data / "cesiumman" / "CesiumMan.glb")
    assert (mesh.num_vertices, mesh.num_faces) == (2338, 4672)
    height = mesh.vertices[:, 1].max() - mesh.vertices[:, 1].min()
    assert 1.45 < height < 1.55


def test_obj_round_trip(tmp_path):
    vertices, faces = grid(5, 0.4)
    pb4u_cpp.save_obj(tmp_path / "grid.obj", vertices, faces)
    mesh = pb4u_cpp.load_mesh(tmp_path / "grid.obj")
    np.testing.assert_array_equal(mesh.vertices, vertices)
    np.testing.assert_array_equal(mesh.faces, faces)
    assert [p.name for p in tmp_path.iterdir()] == ["grid.obj"]


def test_load_options(tmp_path, root):
    path = tmp_path / "tri.obj"
    path.write_text("v 0 0 0\nv 100 0 0\nv 0 0 100\nf 1 2 3\n")
    mesh = pb4u_cpp.load_mesh(path, scale=0.01, up="z")
    np.testing.assert_allclose(mesh.vertices[2], [0.0, 1.0, 0.0], atol=1e-6)
    welded = pb4u_cpp.load_mesh(root / "tests" / "data" / "two_pieces.obj")
    raw = pb4u_cpp.load_mesh(root / "tests" / "data" / "two_pieces.obj", weld=False)
    assert (welded.num_vertices, raw.num_vertices) == (8, 9)
    assert welded.report.welded_vertices == 1 and raw.report.isolated_vertices == 1
    assert welded.source_to_vertex.tolist() == [0, 1, 2, 3, 4, 5, 6, 7, 5]


def test_degenerate_input_is_reported(tmp_path):
    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nv 3 0 0\nv 5 5 5\nf 1 2 3\nf 2 4 5\nf 1 1 2\n")
    mesh = pb4u_cpp.load_mesh(path)
    assert mesh.num_faces == 2
    r = mesh.report
    assert (r.collapsed_faces, r.degenerate_faces, r.isolated_vertices) == (1, 1, 1)


@pytest.mark.parametrize("name, text, phrase", [
    ("missing.obj", None, "does not exist"),
    ("mesh.xyz", "1 2 3\n", "is not supported"),
    ("empty.obj", "", "no vertices"),
    ("points.obj", "v 0 0 0\nv 1 0 0\n", "no triangles"),
    ("range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n", "vertex index"),
    ("nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "non-finite"),
    ("inf.obj", "v 0 0 0\nv 1 inf 0\nv 0 1 0\nf 1 2 3\n", "non-finite"),
    ("junk.stl", "solid x\nnot really\n", "Cannot read"),
])
def test_bad_files_raise_one_sentence(tmp_path, name, text, phrase):
    path = tmp_path / name
    if text is not None:
        path.write_text(text)
    with pytest.raises(pb4u_cpp.Error, match=phrase) as info:
        pb4u_cpp.load_mesh(path)
    message = str(info.value)
    assert "\n" not in message and message.endswith(".")
    assert isinstance(info.value, RuntimeError)


def test_array_arguments_are_checked():
    vertices, faces = grid(2)
    with pytest.raises(ValueError, match=r"vertices must have shape \(N, 3\); got \(9, 2\)"):
        pb4u_cpp.make_mesh(vertices[:, :2], faces)
    with pytest.raises(ValueError, match="faces must hold integers"):
        pb4u_cpp.make_mesh(vertices, faces.astype(np.float32))
    with pytest.raises(ValueError, match=r"got \(24,\)"):
        pb4u_cpp.make_mesh(vertices, faces.ravel())
    with pytest.raises(pb4u_cpp.Error, match="vertex index 99"):
        pb4u_cpp.make_mesh(vertices, np.array([[0, 1, 99]]))
    # float64 and non-contiguous inputs are converted, not refused
    mesh = pb4u_cpp.make_mesh(np.asfortranarray(vertices.astype(np.float64)), faces.astype(np.int64))
    np.testing.assert_array_equal(mesh.vertices, vertices)


def test_supported_formats():
    formats = pb4u_cpp.supported_mesh_formats()
    for ext in ["obj", "ply", "stl", "gltf", "glb", "fbx", "dae"]:
        assert ext in formats
