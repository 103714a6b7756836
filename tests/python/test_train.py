"""The training recipe's pieces: the body shapes, the K draw, the collision schedule, the horizon,
the teacher's loss and target, and the overfit scene's gates."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import pb4u_cpp
from pb4u.graph import GarmentGraph
from pb4u.model import ModelConfig, Pb4uModel
from pb4u.physics import Material
from pb4u.train import (Sequence, Teacher, TrainConfig, collision_weight, edge_stretch, horizon, teacher_loss,
                        training_k, unroll_length)


@pytest.fixture(scope="module")
def scene():
    from pb4u.assets.garments import make_garment
    import pb4u
    v, f, _ = make_garment("tshirt", 400)
    body = pb4u_cpp.load_mesh(pb4u.asset_path("body.obj"))
    frames = np.ascontiguousarray(np.stack([body.vertices, body.vertices]), np.float32)
    faces = np.asarray(body.faces, np.int32)
    queries = (pb4u_cpp.BodyQuery(frames[0], faces), pb4u_cpp.BodyQuery(frames[0], faces))
    return GarmentGraph.build(v, f), frames, faces, queries


def test_each_sequence_draws_a_body_shape_within_the_stated_ranges(scene):
    graph, frames, faces, queries = scene
    seq = Sequence(graph, frames, faces, queries)
    config = TrainConfig()
    rng = np.random.default_rng(3)
    shapes = []
    for _ in range(20):
        seq.reset(rng, config)
        girth, height = seq.shape
        assert config.body_girth_min <= girth <= config.body_girth_max
        assert config.body_height_min <= height <= config.body_height_max
        shapes.append(seq.shape)
        body = seq.body(0)
        base = frames[0]
        # feet stay on the floor, the height scales, the girth scales about the vertical axis
        np.testing.assert_allclose(body[:, 1], base[:, 1] * height, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(body[:, 0] - seq.axis[0], (base[:, 0] - seq.axis[0]) * girth, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(body[:, 2] - seq.axis[2], (base[:, 2] - seq.axis[2]) * girth, rtol=1e-5, atol=1e-6)
    assert len(set(shapes)) == 20
    fixed = Sequence(graph, frames, faces, queries, fixed=True)
    fixed.reset(rng, config)
    assert fixed.shape == (1.0, 1.0) and np.array_equal(fixed.body(0), frames[0])
    assert fixed.material == Material() and fixed.friction == 0.5 and not fixed.pinned.any()


def test_k_is_mostly_drawn_from_the_common_range_with_a_tail_to_k_max():
    model = Pb4uModel(ModelConfig(latent=8, mgn_layers=1, k_max=96))
    config = TrainConfig()
    rng = np.random.default_rng(0)
    ks = np.array([training_k(model, rng, config) for _ in range(4000)])
    assert ks.min() >= 1 and ks.max() <= 96
    tail = (ks > config.k_common).mean()
    assert 0.07 < tail < 0.13
    assert set(range(1, config.k_common + 1)) <= set(ks.tolist())


def test_the_collision_weight_is_held_then_ramped_and_the_horizon_grows():
    config = TrainConfig()
    assert collision_weight(config, 0) == collision_weight(config, config.collision_hold - 1) == 5e3
    assert collision_weight(config, config.collision_hold + config.collision_ramp) == pytest.approx(5e5)
    assert 5e3 < collision_weight(config, config.collision_hold + config.collision_ramp // 2) < 5e5
    assert horizon(config, 0) == config.horizon_start and horizon(config, 10 ** 9) == config.horizon_end
    assert unroll_length(config, 0) == config.unroll_start and unroll_length(config, 10 ** 9) == config.unroll_end


def test_the_teacher_loss_is_zero_at_the_target_and_sees_strain(scene):
    graph = scene[0]
    x = graph.rest.clone()
    loss, parts = teacher_loss(x, x, graph, Material(), 1.0)
    assert float(loss) == 0.0
    shifted, _ = teacher_loss(x + 1e-3, x, graph, Material(), 1.0)   # a rigid 1 mm shift in each axis: 3 units
    assert float(shifted) == pytest.approx(3.0, rel=1e-4)
    stretched = graph.rest * 1.01
    _, parts = teacher_loss(stretched, x, graph, Material(), 1.0)
    assert parts["strain"] == pytest.approx(1.0, rel=1e-2)   # 1% strain everywhere: one unit
    assert float(edge_stretch(stretched, graph).mean()) == pytest.approx(1.01, rel=1e-5)


def test_the_teacher_target_lowers_the_frame_energy_and_takes_a_start(scene):
    graph, frames, faces, queries = scene
    seq = Sequence(graph, frames, faces, queries, fixed=True)
    seq.reset(np.random.default_rng(0), TrainConfig())
    from pb4u.simulate import world_edges
    _, contact_t = world_edges(seq.now, seq.faces, frames[0], frames[0], seq.x, 0.03)
    teacher = Teacher(dataclasses.replace(TrainConfig(), teacher_iterations=2))
    target, report = teacher.target(seq, 1 / 30, contact_t)
    assert report["iterations"] <= 2 and report["energy"] < report["start_energy"]
    coast = seq.x + (seq.x - seq.prev)
    again, report2 = teacher.target(seq, 1 / 30, contact_t, start=target, iterations=1)
    assert report2["iterations"] <= 1 and report2["energy"] <= report["energy"] + 1e-9
    assert torch.isfinite(again).all() and not torch.equal(target, coast)
