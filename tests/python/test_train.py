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
    config = dataclasses.replace(TrainConfig(), free_probability=0.0)   # every body within reach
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


def test_the_refiner_is_block_descent_from_the_networks_result(scene):
    from pb4u.simulate import Refiner, contact_dict, world_edges
    graph, frames, faces, queries = scene
    seq = Sequence(graph, frames, faces, queries, fixed=True)
    seq.reset(np.random.default_rng(0), TrainConfig())
    _, contact_t = world_edges(seq.now, seq.faces, frames[0], frames[0], seq.x, 0.03)
    guess = seq.x + torch.tensor([0.0, -9.81 / 900, 0.0])   # a free fall of one frame, into the body where it touches
    refined = Refiner(graph, 4, 0.03)(guess, seq.x, seq.prev, 1 / 30, seq.acceleration, seq.material, seq.friction,
                                      seq.next, contact_t)
    direct, report = pb4u_cpp.BlockDescent(graph.rest.numpy(), graph.faces.numpy().astype(np.int32)).step(
        seq.x.numpy(), np.zeros_like(seq.x.numpy()), x0=guess.numpy(), material=seq.material.to_cpp(),
        acceleration=[float(a) for a in seq.acceleration],   # the sequence's gravity, rounded to float32 as the refiner's
        body_next=seq.next, contact_t=contact_dict(contact_t), iterations=4, contact_radius=0.03)
    assert report["iterations"] == 4
    np.testing.assert_array_equal(refined.numpy(), direct)
    assert float((refined - guess).abs().max()) > 1e-5      # the sweeps moved it
    with pytest.raises(ValueError, match="at least one sweep"):
        Refiner(graph, 0, 0.03)


def test_a_refined_rollout_refines_each_network_step(scene):
    from pb4u.simulate import Refiner, SceneState, rollout, world_edges
    from pb4u.model import integrate
    graph, frames, faces, _ = scene
    torch.manual_seed(0)
    model = Pb4uModel(ModelConfig(latent=8, mgn_layers=1, k_max=4, parametrisation=2,
                                  l_base=float(graph.mean_edge_length)))
    with torch.no_grad():
        model.decoder[-1].weight.normal_(0.0, 0.01)
    model.eval()
    scene_state = SceneState(graph=graph, body_frames=np.repeat(frames[:1], 4, axis=0), body_faces=faces)
    plain = rollout(model, scene_state, 2, losses=None, limits=None)["positions"]
    refined = rollout(model, scene_state, 2, losses=None, limits=None, refine=3)["positions"]
    assert torch.equal(plain[0], refined[0])
    # frame 1 by hand: the network's step, then three sweeps
    x = refined[0]
    query = pb4u_cpp.BodyQuery(frames[0], faces)
    world, contact_t = world_edges(query, faces, frames[0], frames[0], x, model.config.contact_radius)
    pinned = torch.zeros(graph.num_vertices, dtype=torch.bool)
    with torch.no_grad():
        update = model(graph, x, x, 1 / 30, scene_state.acceleration, scene_state.material, 0.5, pinned, world)
    guess = integrate(x, x, update, pinned, x)
    by_hand = Refiner(graph, 3, model.config.contact_radius)(guess, x, x, 1 / 30, scene_state.acceleration,
                                                              scene_state.material, 0.5, query, contact_t)
    np.testing.assert_allclose(refined[1].numpy(), by_hand.numpy(), atol=1e-6)
    assert float((refined[1] - plain[1]).abs().max()) > 1e-6


def test_smoke_training_in_the_refined_loop(tmp_path):
    import json
    from pb4u.train import main
    assert main(["--smoke", "--out", str(tmp_path), "--quiet", "--steps", "12", "--refine", "2"]) == 0
    state = torch.load(tmp_path / "latest.pt", weights_only=False)
    assert json.loads(state["train_config"])["refine"] == 2 and state["step"] == 12


def test_a_share_of_the_sequences_falls_freely_with_the_body_out_of_reach(scene):
    from pb4u.train import FREE_OFFSET
    graph, frames, faces, queries = scene
    seq = Sequence(graph, frames, faces, queries)
    config = dataclasses.replace(TrainConfig(), free_probability=0.5)
    rng = np.random.default_rng(1)
    free = []
    for _ in range(40):
        seq.reset(rng, config)
        free.append(seq.free)
        if seq.free:
            assert not seq.pinned.any() and torch.equal(seq.x, graph.rest)
            body = seq.body(0)
            assert float(np.linalg.norm(body.mean(0) - frames[0].mean(0))) > 900
            near = pb4u_cpp.BodyQuery(body, faces).closest(np.ascontiguousarray(seq.x.numpy()), 0.03)
            assert (near["face"] < 0).all()
        else:
            assert float(np.abs(seq.body(0).mean(0) - frames[0].mean(0)).max()) < 0.5
    assert 10 < sum(free) < 30
    fixed = Sequence(graph, frames, faces, queries, fixed=True)
    for _ in range(5):
        fixed.reset(rng, config)
        assert not fixed.free
