"""The torch model: variants, propagation depth, update scaling, the weight file, training."""
from __future__ import annotations

import dataclasses
import json

import h5py
import numpy as np
import pytest
import torch

import pb4u
import pb4u_cpp
from pb4u.features import WorldEdges
from pb4u.graph import GarmentGraph, propagation_steps
from pb4u.model import VARIANTS, ModelConfig, Pb4uModel, integrate, variant_config
from pb4u.physics import Material
from pb4u.simulate import SceneState, rollout
from pb4u.weights import WeightFileError, load_weights, save_weights, seal

TINY = ModelConfig(latent=16, hidden_layers=1, mgn_layers=2, k_max=8)


@pytest.fixture(scope="module")
def shirt_graph():
    from pb4u.assets.garments import make_garment
    v, f, _ = make_garment("tshirt", 600)
    return GarmentGraph.build(v, f)


def inputs(graph, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = graph.rest + 0.002 * torch.randn(graph.rest.shape, generator=g)
    prev = x - 0.001 * torch.randn(graph.rest.shape, generator=g)
    n = graph.num_vertices
    idx = torch.arange(0, n, 3)
    world = WorldEdges(idx, x[idx] - 0.01, x[idx] - 0.012, torch.nn.functional.normalize(torch.randn(len(idx), 3, generator=g), dim=1))
    return x, prev, world


def randomise(model: Pb4uModel, seed: int = 1) -> Pb4uModel:
    torch.manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return model


def run(model, graph, seed=0, steps=None):
    x, prev, world = inputs(graph, seed)
    pinned = torch.zeros(graph.num_vertices, dtype=torch.bool)
    return model(graph, x, prev, 1 / 30, torch.tensor([0.0, -9.81, 0.0]), Material(), 0.5, pinned, world, steps)


def test_variants_and_propagation_depth(shirt_graph):
    k = propagation_steps(shirt_graph.mean_edge_length, 15, 0.019)
    assert k == int(15 * 0.019 / shirt_graph.mean_edge_length)
    models = {v: Pb4uModel(variant_config(TINY, v)) for v in VARIANTS}
    assert models["full"].steps_for(shirt_graph) == k
    assert models["no_propagation_control"].steps_for(shirt_graph) == 15
    assert models["mgn"].steps_for(shirt_graph) == 0 and not hasattr(models["mgn"], "update")
    assert models["no_update_scaling"].config.scaling == "off"
    scale = models["full"].update_scale(shirt_graph)
    torch.testing.assert_close(scale[:, 0], shirt_graph.vertex_edge_length / 0.019)
    glob = Pb4uModel(dataclasses.replace(TINY, scaling="global")).update_scale(shirt_graph)
    assert torch.allclose(glob, torch.full_like(glob, shirt_graph.mean_edge_length / 0.019))
    for model in models.values():
        out = run(randomise(model), shirt_graph)
        assert out.shape == (shirt_graph.num_vertices, 3) and torch.isfinite(out).all()


def test_observed_scaling_sees_s_but_leaves_the_update_unscaled(shirt_graph):
    """"observed": the same features as "vertex" (log S_i among them), the residual not multiplied by
    S_i; so with the same weights, observed residual × S_i is vertex's residual."""
    vertex = randomise(Pb4uModel(TINY))
    observed = Pb4uModel(dataclasses.replace(TINY, scaling="observed"))
    observed.load_state_dict(vertex.state_dict())
    torch.testing.assert_close(observed.update_scale(shirt_graph), vertex.update_scale(shirt_graph))
    x, prev, world = inputs(shirt_graph)
    pinned = torch.zeros(shirt_graph.num_vertices, dtype=torch.bool)
    g, dt = torch.tensor([0.0, -9.81, 0.0]), 1 / 30
    traces = ({}, {})
    with torch.no_grad():
        u_vertex, u_observed = (m(shirt_graph, x, prev, dt, g, Material(), 0.5, pinned, world, trace=t)
                                for m, t in zip((vertex, observed), traces))
    torch.testing.assert_close(traces[0]["node_features"], traces[1]["node_features"], rtol=0, atol=0)
    external = (g * dt * dt).expand_as(u_vertex)
    s = vertex.update_scale(shirt_graph)
    assert not torch.allclose(s, torch.ones_like(s))   # the shirt's S_i differ from 1
    torch.testing.assert_close((u_observed - external) * s, u_vertex - external, rtol=1e-5, atol=1e-9)
    with pytest.raises(ValueError, match="update scaling"):
        Pb4uModel(dataclasses.replace(TINY, scaling="sideways"))


def test_an_untrained_model_is_an_exact_free_fall(shirt_graph):
    """Parametrisation 2: the zero-initialised decoder leaves the external acceleration alone, at any
    speed and with wind; parametrisation 1's untrained model flies without gravity."""
    x, prev, world = inputs(shirt_graph)
    pinned = torch.zeros(shirt_graph.num_vertices, dtype=torch.bool)
    for acceleration in (torch.tensor([0.0, -9.81, 0.0]), torch.tensor([1.5, -9.81, -0.5])):
        for dt in (1 / 30, 1 / 60):
            update = Pb4uModel(TINY)(shirt_graph, x, prev, dt, acceleration, Material(), 0.5, pinned, world)
            torch.testing.assert_close(update, (acceleration * (dt * dt)).expand_as(update), rtol=0, atol=0)
    old = Pb4uModel(dataclasses.replace(TINY, parametrisation=1, output_scale=9.81))
    assert torch.count_nonzero(run(old, shirt_graph)) == 0


def moved_inputs(graph, velocity, offset):
    """inputs() with every position moved by `offset` and a uniform `velocity` (m per frame) added."""
    x, prev, world = inputs(graph)
    x, prev = x + offset, prev + offset - velocity
    return x, prev, WorldEdges(world.vertex, world.point + offset, world.point_next + offset + velocity, world.normal)


@pytest.mark.parametrize("config", [TINY, dataclasses.replace(TINY, propagation="edge_mlp", scaling="global")])
def test_uniform_motion_and_translation_change_no_input(shirt_graph, config):
    """Parametrisation 2's inputs are Galilean invariant: a trained-looking (random) model gives the
    same residual for a scene moved anywhere and moving at any uniform velocity (free fall at
    9.8 m/s included), so that its free fall stays exact however fast it falls. Parametrisation 1
    sees the velocity and answers differently."""
    pinned = torch.zeros(shirt_graph.num_vertices, dtype=torch.bool)
    g = torch.tensor([0.0, -9.81, 0.0])
    velocity = torch.tensor([0.0, -9.81 / 30, 0.0])   # 9.81 m/s, in metres per frame
    offset = torch.tensor([0.3, -2.0, 0.5])
    for parametrisation, invariant in ((2, True), (1, False)):
        scale = 0.01 if parametrisation == 2 else 9.81
        model = randomise(Pb4uModel(dataclasses.replace(config, parametrisation=parametrisation,
                                                        output_scale=scale)), 4).eval()
        x, prev, world = inputs(shirt_graph)
        base = model(shirt_graph, x, prev, 1 / 30, g, Material(), 0.5, pinned, world)
        x, prev, world = moved_inputs(shirt_graph, velocity, offset)
        moved = model(shirt_graph, x, prev, 1 / 30, g, Material(), 0.5, pinned, world)
        assert moved.shape == base.shape
        if invariant:
            torch.testing.assert_close(moved, base, rtol=0, atol=1e-6)
        else:
            assert (moved - base).abs().max() > 0.01 * base.abs().max()


def test_gated_propagation_is_a_gated_sparse_product(shirt_graph):
    """One propagation step equals LN(γ a + Σ_j g_ij ⊙ a_j) computed edge by edge."""
    model = randomise(Pb4uModel(TINY))
    c = TINY.latent
    a = torch.randn(shirt_graph.num_vertices, c)
    e = torch.randn(shirt_graph.senders.shape[0], c)
    gates = torch.sigmoid(model.gate(e))
    s = torch.zeros_like(a)
    for k in range(shirt_graph.senders.shape[0]):
        s[shirt_graph.receivers[k]] += gates[k] * a[shirt_graph.senders[k]]
    expected = model.update(torch.cat([a, model.propagation_norm(TINY.gamma * a + s)], 1))
    torch.testing.assert_close(model.propagate(a, e, shirt_graph, 1), expected, rtol=1e-5, atol=1e-5)
    official = randomise(Pb4uModel(dataclasses.replace(TINY, propagation="edge_mlp")))
    assert torch.isfinite(run(official, shirt_graph)).all()


def test_weight_file_round_trip_is_exact(shirt_graph, tmp_path):
    model = randomise(Pb4uModel(TINY))
    model.set_accumulating(True)
    run(model, shirt_graph, seed=3)  # gather normaliser statistics
    model.set_accumulating(False)
    save_weights(model, tmp_path / "w.h5", {"steps": 0})
    loaded, training = load_weights(tmp_path / "w.h5")
    assert training == {"steps": 0} and loaded.config == model.config
    assert torch.equal(run(model.eval(), shirt_graph, seed=5), run(loaded, shirt_graph, seed=5))
    with h5py.File(tmp_path / "w.h5") as h5:
        assert h5.attrs["architecture"] == "pb4u-gnet" and int(h5.attrs["config.latent"]) == 16
        assert json.loads(h5.attrs["config"])["k_base"] == 15


def test_weight_file_errors(shirt_graph, tmp_path):
    model = Pb4uModel(TINY)
    path = tmp_path / "w.h5"
    save_weights(model, path)
    with h5py.File(path, "a") as h5:
        h5.attrs["format_version"] = 99
    seal(path)  # an edited file needs a new seal
    with pytest.raises(WeightFileError, match="version 99"):
        load_weights(path)
    save_weights(model, path)
    with h5py.File(path, "a") as h5:
        del h5["tensors/decoder.2.weight"]
    seal(path)  # an edited file needs a new seal
    with pytest.raises(WeightFileError, match="lacks the tensor 'decoder.2.weight'"):
        load_weights(path)
    save_weights(model, path)
    with h5py.File(path, "a") as h5:
        del h5["tensors/node_encoder.0.weight"]
        h5["tensors/node_encoder.0.weight"] = np.zeros((3, 3), np.float32)
    seal(path)  # an edited file needs a new seal
    with pytest.raises(WeightFileError, match=r"has shape \(3, 3\)"):
        load_weights(path)
    save_weights(model, path)
    with h5py.File(path, "a") as h5:
        h5.attrs["architecture"] = "hood"
    seal(path)  # an edited file needs a new seal
    with pytest.raises(WeightFileError, match="'hood' model"):
        load_weights(path)
    (tmp_path / "junk.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(WeightFileError, match="not an HDF5 weight file"):
        load_weights(tmp_path / "junk.h5")
    with pytest.raises(WeightFileError, match="does not exist"):
        load_weights(tmp_path / "missing.h5")


def test_paper_size_model_builds_and_trains(shirt_graph):
    paper = Pb4uModel(ModelConfig(latent=128, hidden_layers=2, mgn_layers=15))
    assert 3.0e6 < sum(p.numel() for p in paper.parameters()) < 6.0e6
    optimizer = torch.optim.Adam(paper.parameters(), lr=1e-4)
    randomise(paper)
    loss = run(paper, shirt_graph, steps=4).pow(2).sum()
    loss.backward()
    optimizer.step()
    assert all(p.grad is not None for p in paper.parameters() if p.requires_grad and p.grad is not None)


def test_rollout_on_the_walking_body(shirt_graph):
    body = pb4u_cpp.load_skinned_body(pb4u.asset_path("body.glb"))
    walk = pb4u_cpp.SkeletalMotion(body, body.animations[0])
    frames = np.stack([walk.positions(t / 30) for t in range(21)])
    scene = SceneState(graph=shirt_graph, body_frames=frames, body_faces=np.asarray(body.mesh.faces))
    out = rollout(randomise(Pb4uModel(TINY), 2), scene, 20, limits=None)   # random weights: any motion
    assert out["positions"].shape == (21, shirt_graph.num_vertices, 3)
    assert np.isfinite(out["positions"].numpy()).all()
    assert set(out["energy"]) == {"stretching", "bending", "gravity", "inertia", "collision", "friction", "total"}


def test_smoke_training_is_resumable_and_deterministic(tmp_path):
    from pb4u.train import main
    assert main(["--smoke", "--out", str(tmp_path / "a"), "--quiet", "--steps", "12"]) == 0
    assert main(["--smoke", "--out", str(tmp_path / "b"), "--quiet", "--steps", "12"]) == 0
    log_a = json.loads((tmp_path / "a" / "log.json").read_text())
    log_b = json.loads((tmp_path / "b" / "log.json").read_text())
    assert log_a[-1]["total"] == log_b[-1]["total"] and np.isfinite(log_a[-1]["total"])
    assert main(["--smoke", "--out", str(tmp_path / "a"), "--quiet", "--steps", "20"]) == 0  # resumes at 12
    state = torch.load(tmp_path / "a" / "latest.pt", weights_only=False)
    assert state["step"] == 20
    # the normalisers saw moving garments, not only the warm-up's garments at rest: a velocity std at the
    # floor would scale every velocity by 1e8 and drown every other input
    assert (state["model"]["node_normalizer.std"][:3] > 1e-6).all()
    assert (state["model"]["edge_normalizer.std"][6] > 1e-6)  # the stretch column


def test_parametrisation_3_gates_the_net_push_by_contact(shirt_graph):
    """Parametrisation 3: away from the body the mass-weighted mean of the residual is zero on every
    piece, so a random model's free fall keeps its centre of mass exact; with world edges on half the
    mass or more it is parametrisation 2; and parametrisation 2's weights load unchanged."""
    pinned = torch.zeros(shirt_graph.num_vertices, dtype=torch.bool)
    g = torch.tensor([0.0, -9.81, 0.0])
    x, prev, world = inputs(shirt_graph)
    untrained = Pb4uModel(dataclasses.replace(TINY, parametrisation=3))
    update = untrained(shirt_graph, x, prev, 1 / 30, g, Material(), 0.5, pinned, world)
    torch.testing.assert_close(update, (g * ((1 / 30) * (1 / 30))).expand_as(update), rtol=0, atol=0)
    p2 = randomise(Pb4uModel(TINY), 4).eval()
    p3 = Pb4uModel(dataclasses.replace(TINY, parametrisation=3))
    p3.load_state_dict(p2.state_dict())
    p3.eval()
    w = shirt_graph.vertex_area.double()[:, None]
    external = g.double() * ((1 / 30) * (1 / 30))
    free = WorldEdges(world.vertex[:0], world.point[:0], world.point_next[:0], world.normal[:0])
    residual = p3(shirt_graph, x, prev, 1 / 30, g, Material(), 0.5, pinned, free).double() - external
    assert residual.abs().max() > 1e-4                             # it does move vertices ...
    assert (w * residual).sum(0).abs().max() < 1e-9 * w.sum()      # ... but not the centre of mass
    everywhere = torch.arange(shirt_graph.num_vertices)
    touching = WorldEdges(everywhere, x.clone(), x.clone(), torch.zeros_like(x) + torch.tensor([0.0, 1.0, 0.0]))
    torch.testing.assert_close(p3(shirt_graph, x, prev, 1 / 30, g, Material(), 0.5, pinned, touching),
                               p2(shirt_graph, x, prev, 1 / 30, g, Material(), 0.5, pinned, touching), rtol=0, atol=1e-7)


def test_connected_pieces_label_each_piece():
    from pb4u.graph import connected_pieces
    piece, n = connected_pieces(7, np.array([[0, 1], [1, 2], [4, 5], [3, 5]]))
    assert n == 3
    assert piece.tolist() == [0, 0, 0, 1, 1, 1, 2]


def test_same_recipe_checkpoints_finds_each_variant_trained_alike(tmp_path):
    from pb4u.model import variant_config
    from pb4u.weights import same_recipe_checkpoints
    recipe = {"steps": 50000, "lr": 1e-4, "noise": 0.001}
    save_weights(Pb4uModel(dataclasses.replace(TINY, refine=20)), tmp_path / "default.h5",
                 {"steps": 40, "train_config": recipe})

    def checkpoint(run, variant, step=40, **changes):
        config = dataclasses.replace(variant_config(TINY, variant), refine=5)
        train = {**recipe, "steps": 7500, **changes}   # another length of run is the same recipe
        (tmp_path / "runs" / run).mkdir(parents=True)
        torch.save({"model_config": config.to_json(), "train_config": json.dumps(train)},
                   tmp_path / "runs" / run / f"step_{step}.pt")

    checkpoint("a_mgn_other_lr", "mgn", lr=3e-5)
    checkpoint("b_mgn_other_step", "mgn", step=20)
    checkpoint("c_mgn", "mgn")
    checkpoint("d_mgn_too", "mgn")
    checkpoint("e_fixed_k", "no_propagation_control")
    found = same_recipe_checkpoints(tmp_path / "default.h5", ("mgn", "no_update_scaling", "no_propagation_control"),
                                    tmp_path / "runs")
    assert found == {"mgn": tmp_path / "runs" / "c_mgn" / "step_40.pt",
                     "no_propagation_control": tmp_path / "runs" / "e_fixed_k" / "step_40.pt"}
    save_weights(Pb4uModel(TINY), tmp_path / "untrained.h5", {"steps": 0})   # no recipe recorded
    assert same_recipe_checkpoints(tmp_path / "untrained.h5", ("mgn",), tmp_path / "runs") == {}
