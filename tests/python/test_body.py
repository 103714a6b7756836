"""Bodies through pb4u_cpp: nearest points, penetration and push-out, skinned bodies and motions."""
from __future__ import annotations

import numpy as np
import pytest

import pb4u
import pb4u_cpp


def brute_force_distance(vertices, faces, points):
    """Unsigned distance of points to a triangle mesh by sampling each triangle densely."""
    s, t = np.meshgrid(np.linspace(0, 1, 41), np.linspace(0, 1, 41))
    keep = s + t <= 1.0
    bary = np.stack([1 - s[keep] - t[keep], s[keep], t[keep]], 1)
    samples = np.einsum("kc,fcd->fkd", bary, vertices[faces]).reshape(-1, 3)
    return np.min(np.linalg.norm(points[:, None] - samples[None], axis=2), axis=1)


def test_nearest_points_are_exact_and_signed():
    body = pb4u_cpp.load_mesh(pb4u.asset_path("body.obj"))
    query = pb4u_cpp.BodyQuery(body.vertices, body.faces)
    rng = np.random.default_rng(1)
    # points around the chest, some inside
    points = (np.array([0.0, 1.25, 0.0]) + rng.normal(scale=0.12, size=(40, 3))).astype(np.float32)
    near = query.closest(points)
    assert (near["face"] >= 0).all()
    local = np.unique(body.faces[near["face"]])  # only triangles near the hits matter
    sub = np.isin(body.faces, local).all(1)
    expected = brute_force_distance(body.vertices.astype(np.float64), body.faces[sub], points.astype(np.float64))
    np.testing.assert_allclose(np.abs(near["distance"]), expected, atol=5e-4)
    assert (near["distance"] <= np.linalg.norm(points - near["point"], axis=1) + 1e-6).all()
    from pb4u.assets.mannequin import body_distance
    sign_agrees = np.sign(near["distance"]) == np.sign(body_distance(points.astype(np.float64)))
    assert sign_agrees.mean() > 0.95  # the remeshed surface is within millimetres of the implicit one
    far = query.closest(points, radius=1e-4)
    assert (far["face"] == -1).mean() > 0.9
    # a hint (a face per point to try first) leaves the answer the nearest point, whatever it is
    for hint in (near["face"], rng.integers(0, len(body.faces), len(points)), np.full(len(points), -1)):
        hinted = query.closest(points + np.float32(1e-3), hint=hint)
        plain = query.closest(points + np.float32(1e-3))
        np.testing.assert_allclose(hinted["distance"], plain["distance"], atol=1e-6)
        np.testing.assert_allclose(hinted["point"], plain["point"], atol=1e-6)
    with pytest.raises(ValueError, match="hint must be"):
        query.closest(points, hint=near["face"][:3])


@pytest.mark.parametrize("garment, share, depth", [("female_tshirt", 0.15, 0.010), ("female_leggings", 0.11, 0.005),
                                                   ("male_jacket_open_front", 0.01, 0.013)])
def test_makehuman_penetration_and_push_out(shared_data, garment, share, depth):
    sex = garment.split("_")[0]
    body = pb4u_cpp.load_mesh(shared_data / "makehuman" / f"{sex}_body_generic.obj")
    query = pb4u_cpp.BodyQuery(body.vertices, body.faces)
    cloth = pb4u_cpp.load_mesh(shared_data / "makehuman" / f"{garment}.obj")
    report = pb4u_cpp.find_penetrations(query, cloth.vertices)
    assert report["count"] / cloth.num_vertices == pytest.approx(share, abs=0.01)
    assert report["max_depth"] == pytest.approx(depth, abs=0.0015)
    moved, before = pb4u_cpp.push_out(query, cloth.vertices, margin=0.002)
    assert before["count"] == report["count"]
    assert pb4u_cpp.find_penetrations(query, moved)["count"] == 0
    untouched = np.setdiff1d(np.arange(cloth.num_vertices), report["vertices"])
    np.testing.assert_array_equal(moved[untouched], cloth.vertices[untouched])


def test_cesiumman_walks(shared_data):
    body = pb4u_cpp.load_skinned_body(shared_data / "cesiumman" / "CesiumMan.glb")
    assert body.mesh.num_vertices == 2338 and len(body.animations) == 1
    np.testing.assert_allclose(body.rest_positions(), body.mesh.vertices, atol=1e-6)
    walk = pb4u_cpp.SkeletalMotion(body, body.animations[0], loop=True)
    frames = np.stack([walk.positions(t) for t in np.arange(0.0, 2.0, 1 / 30)])
    feet = np.argsort(body.mesh.vertices[:, 1])[:50]
    assert np.ptp(frames[:, feet, 2], axis=0).max() > 0.3
    speed = np.linalg.norm(np.diff(frames, axis=0), axis=2).max() * 30
    assert 2.0 < speed < 3.2


def test_mannequin_procedural_motions_and_velocity():
    body = pb4u_cpp.load_skinned_body(pb4u.asset_path("body.glb"))
    assert body.joint_names[1] == "pelvis"
    weights = np.asarray(body.weights)
    np.testing.assert_allclose(weights.sum(1), 1.0, atol=1e-5)
    for kind in ["walk", "arm_raise", "torso_twist", "squat", "jump", "spin"]:
        params = pb4u_cpp.random_motion_params(kind, 5)
        motion = pb4u_cpp.SkeletalMotion(body, pb4u_cpp.procedural_motion(body, params))
        assert motion.duration == pytest.approx(params["duration"])
        p0, p1 = motion.positions(0.5), motion.positions(0.5 + 1e-3)
        v = motion.velocities(0.5, 1e-3)
        np.testing.assert_allclose(v, (motion.positions(0.5 + 5e-4) - motion.positions(0.5 - 5e-4)) / 1e-3,
                                   atol=1e-2)
        assert np.isfinite(p1).all() and np.abs(p1 - p0).max() < 0.01
    spin = pb4u_cpp.procedural_motion(body, {"kind": "spin", "turns_per_second": 1.0, "ramp": 0.2, "duration": 2.0})
    motion = pb4u_cpp.SkeletalMotion(body, spin)
    hand = np.argmax(body.mesh.vertices[:, 0])
    angles = [np.arctan2(motion.positions(t)[hand, 2], motion.positions(t)[hand, 0]) for t in (1.0, 1.25)]
    turned = (angles[0] - angles[1]) % (2 * np.pi)
    assert turned == pytest.approx(np.pi / 2, abs=0.05)  # a quarter turn in 0.25 s at 1 turn/s
    with pytest.raises(pb4u_cpp.Error, match="walk, arm_raise"):
        pb4u_cpp.random_motion_params("moonwalk", 0)


def test_sequences_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    frames = rng.normal(size=(6, 20, 3)).astype(np.float32)
    faces = np.array([[0, 1, 2], [2, 3, 4]], np.int32)
    pb4u_cpp.write_pc2(tmp_path / "body.pc2", frames)
    back, start, rate = pb4u_cpp.read_pc2(tmp_path / "body.pc2")
    np.testing.assert_array_equal(back, frames)
    header = (tmp_path / "body.pc2").read_bytes()[:12]
    assert header == b"POINTCACHE2\0"
    pb4u_cpp.write_obj_sequence(str(tmp_path / "f_###.obj"), frames, faces)
    np.testing.assert_array_equal(pb4u_cpp.read_obj_sequence(str(tmp_path / "f_###.obj")), frames)
    seq = pb4u_cpp.SequenceMotion(frames, fps=10.0)
    np.testing.assert_allclose(seq.positions(0.25), 0.5 * (frames[2] + frames[3]), atol=1e-6)
    with pytest.raises(ValueError, match="frames"):
        pb4u_cpp.SequenceMotion(frames[0], fps=10.0)


def test_shipped_body_carries_a_walk():
    body = pb4u_cpp.load_skinned_body(pb4u.asset_path("body.glb"))
    assert [a.name for a in body.animations] == ["walk"] and body.animations[0].duration == pytest.approx(2.0)
    walk = pb4u_cpp.SkeletalMotion(body, body.animations[0], loop=True)
    feet = body.mesh.vertices[:, 1] < 0.08
    stride = np.ptp(np.stack([walk.positions(t)[feet, 2] for t in np.linspace(0, 2, 21)]), axis=0).max()
    assert stride > 0.2
    np.testing.assert_allclose(walk.positions(0.0), body.mesh.vertices, atol=1e-4)
    np.testing.assert_allclose(walk.positions(2.5), walk.positions(0.5), atol=1e-5)  # it loops


def test_push_out_with_edges_keeps_the_shirt_whole(root):
    """The shirt lifted 0.5 m has its hem inside the shoulders (up to 5.6 cm): each vertex pushed out
    alone tears edges to 10 times their length; relaxed with the mesh's edges, none is stretched by
    more than 1% and none stays inside. The binding refuses edges without lengths."""
    from pb4u._paths import asset_path
    from pb4u.simulate import push_out_mesh
    shirt = pb4u_cpp.load_mesh(asset_path("shirt.obj"))
    body = pb4u_cpp.load_mesh(asset_path("body.obj"))
    query = pb4u_cpp.BodyQuery(body.vertices, body.faces)
    lifted = np.asarray(shirt.vertices) + np.float32([0.0, 0.5, 0.0])
    moved, report = push_out_mesh(query, lifted, shirt.vertices, shirt.faces)
    assert report["count"] == 168 and report["max_depth"] == pytest.approx(0.0564, abs=1e-3)
    assert report["converged"] and report["max_stretch"] <= 1.01 and report["naive_stretch"] > 8
    assert pb4u_cpp.find_penetrations(query, moved)["count"] == 0
    edges = np.asarray(pb4u_cpp.build_topology(shirt).edges)
    rest = np.linalg.norm(shirt.vertices[edges[:, 0]] - shirt.vertices[edges[:, 1]], axis=1)
    assert (np.linalg.norm(moved[edges[:, 0]] - moved[edges[:, 1]], axis=1) / rest).max() < 1.011
    with pytest.raises(ValueError, match="both edges and rest_lengths"):
        pb4u_cpp.push_out(query, lifted, edges=edges)
    with pytest.raises(ValueError, match="one length per edge"):
        pb4u_cpp.push_out(query, lifted, edges=edges, rest_lengths=rest[:-1])
