"""The project's own body and garments, the resolution levels, resampling and rigging."""
from __future__ import annotations

import numpy as np
import pytest

import pb4u
import pb4u_cpp
from pb4u.assets.garments import GARMENTS, LEVELS, make_garment
from pb4u.assets.meshing import signed_volume
from pb4u.assets.resample import resample
from pb4u.assets.rig import fit_skeleton, nearest_bone_weights

EXPECTED_LOOPS = {"tshirt": 4, "tanktop": 4, "longsleeve": 4, "skirt": 2, "dress": 4, "cardigan": 3}


def check_levels(meshes: dict, loops: int) -> None:
    """Each level within 5% of its triangle count, with good triangles, the same boundary loops,
    and the same surface (areas within 1% of each other)."""
    areas = []
    for level, (v, f, stats) in meshes.items():
        assert abs(stats["triangles"] - LEVELS[level]) <= 0.05 * LEVELS[level], (level, stats)
        assert stats["min_angle"] > 10.0 and stats["share_under_20"] < 0.005, (level, stats)
        topo = pb4u_cpp.build_topology(len(v), f)
        assert len(topo.boundary_loops) == loops and not topo.non_manifold_edges
        areas.append(stats["area"])
    assert (max(areas) - min(areas)) / max(areas) < 0.01, areas


def test_shipped_body_is_closed_and_outward():
    body = pb4u_cpp.load_mesh(pb4u.asset_path("body.obj"))
    assert 10000 <= body.num_vertices <= 25000
    topo = pb4u_cpp.build_topology(body)
    assert not topo.boundary_loops and not topo.non_manifold_edges
    assert signed_volume(body.vertices, body.faces) > 0.03  # about 60 litres, facing out
    height = np.ptp(body.vertices[:, 1])
    assert 1.65 < height < 1.8


def test_shipped_shirt_sits_outside_the_body():
    body = pb4u_cpp.load_mesh(pb4u.asset_path("body.obj"))
    shirt = pb4u_cpp.load_mesh(pb4u.asset_path("shirt.obj"))
    near = pb4u_cpp.BodyQuery(body.vertices, body.faces).closest(shirt.vertices)
    assert (near["distance"] < 0).mean() < 0.02
    normals = pb4u_cpp.vertex_normals(shirt.vertices, shirt.faces)
    assert (np.einsum("ij,ij->i", normals, shirt.vertices - near["point"]) > 0).mean() > 0.9  # faces out


def test_tshirt_levels(tshirt_levels):
    assert set(tshirt_levels) == set(LEVELS)
    check_levels(tshirt_levels, loops=4)


@pytest.mark.parametrize("kind", sorted(GARMENTS))
def test_every_garment_type(kind):
    v, f, stats = make_garment(kind, 3000)
    assert abs(stats["triangles"] - 3000) <= 150
    topo = pb4u_cpp.build_topology(len(v), f)
    assert len(topo.boundary_loops) == EXPECTED_LOOPS[kind]
    assert topo.inconsistent_winding_edges == 0 and not topo.non_manifold_edges


def test_makehuman_levels(shared_data):
    source = pb4u_cpp.load_mesh(shared_data / "makehuman" / "female_tshirt.obj")
    meshes = {level: resample(source.vertices, source.faces, n) for level, n in LEVELS.items()}
    check_levels(meshes, loops=4)
    source_area = pb4u_cpp.rest_geometry(source.vertices, pb4u_cpp.build_topology(source)).total_area
    for v, f, stats in meshes.values():
        assert abs(stats["area"] / source_area - 1.0) < 0.01


def test_resample_keeps_boundary_of_inconsistently_wound_jacket(shared_data):
    source = pb4u_cpp.load_mesh(shared_data / "makehuman" / "female_jacket_longsleeve.obj")
    v, f, stats = resample(source.vertices, source.faces, 11000)
    topo = pb4u_cpp.build_topology(len(v), f)
    assert len(topo.boundary_loops) == 3 and topo.inconsistent_winding_edges == 0


def test_rigging_a_makehuman_body(shared_data, tmp_path):
    from pb4u.assets.rig import write_rigged_glb
    mesh = pb4u_cpp.load_mesh(shared_data / "makehuman" / "female_body_generic.obj")
    joints = fit_skeleton(mesh.vertices)
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    for name in ("elbow_l", "knee_r", "wrist_r", "ankle_l"):
        assert np.all(np.asarray(joints[name][1]) > lo) and np.all(np.asarray(joints[name][1]) < hi)
    # a limb joint sits inside its limb: the body's nearest surface is a few centimetres away
    q = pb4u_cpp.BodyQuery(mesh.vertices, mesh.faces)
    d = q.closest(np.array([joints[n][1] for n in ("elbow_l", "knee_l", "ankle_r")], np.float32))["distance"]
    assert (d < 0).all() and (d > -0.08).all()
    write_rigged_glb(tmp_path / "body.glb", mesh.vertices, mesh.faces, joints,
                     nearest_bone_weights(mesh.vertices, joints))
    body = pb4u_cpp.load_skinned_body(tmp_path / "body.glb")
    np.testing.assert_allclose(body.rest_positions(), mesh.vertices, atol=1e-5)
    raise_arms = pb4u_cpp.SkeletalMotion(body, pb4u_cpp.procedural_motion(body, {"kind": "arm_raise", "duration": 2}))
    up = raise_arms.positions(1.0)
    hand = np.argmax(mesh.vertices[:, 0])
    assert up[hand, 1] > mesh.vertices[hand, 1] + 0.3  # the left hand went up
    feet = mesh.vertices[:, 1] < lo[1] + 0.05
    assert np.abs(up[feet] - mesh.vertices[feet]).max() < 1e-3  # the feet stayed


def test_assets_command_line(tmp_path):
    from pb4u.assets.__main__ import main
    assert main(["garment", "--type", "skirt", "--triangles", "1500", "--out", str(tmp_path / "s.obj")]) == 0
    assert pb4u_cpp.load_mesh(tmp_path / "s.obj").num_faces == pytest.approx(1500, rel=0.05)
    assert main(["resample", "--mesh", str(tmp_path / "s.obj"), "--triangles", "3000",
                 "--out", str(tmp_path / "r.obj")]) == 0
    assert main(["resample", "--mesh", str(tmp_path / "missing.obj"), "--triangles", "3000",
                 "--out", str(tmp_path / "x.obj")]) == 1
    assert not (tmp_path / "x.obj").exists()
