"""pb4u.lowpass: the long-range part of a displacement keeps uniform motion, damps short waves by
the stated factor whatever the mesh's resolution, and its torch gradient is the adjoint; the
teacher loss with it scores only the long-range error, and tools/lowpass_probe.py writes its rows."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import load_tool

from pb4u.graph import GarmentGraph
from pb4u.lowpass import LowPass, cotangent_stiffness
from pb4u.physics import Material
from pb4u.train import teacher_loss


def grid(n: int, size: float = 1.0):
    """An n×n-vertex square sheet in the xz plane, size metres wide."""
    s = np.linspace(0.0, size, n)
    xx, zz = np.meshgrid(s, s, indexing="ij")
    v = np.stack([xx.ravel(), np.zeros(n * n), zz.ravel()], 1).astype(np.float32)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)
    return v, f


def test_the_stiffness_has_rows_that_sum_to_zero_and_the_areas_sum_to_the_mesh_area():
    v, f = grid(9, 0.5)
    k = cotangent_stiffness(v, f)
    np.testing.assert_allclose(np.asarray(k.sum(1)).ravel(), 0.0, atol=1e-12)
    assert abs(k - k.T).max() < 1e-12
    assert LowPass(GarmentGraph.build(v, f), 0.05).area.sum() == pytest.approx(0.25, rel=1e-6)
    # the cotangent form of a linear field's Dirichlet energy: ½ dᵀKd = ½ |∇d|² · area
    d = v[:, 0].astype(np.float64)
    assert 0.5 * d @ (k @ d) == pytest.approx(0.5 * 0.25, rel=1e-9)


def test_uniform_motion_is_kept_exactly_and_a_short_wave_is_damped_by_the_stated_factor():
    length = 0.05
    # the same sheet at two resolutions (10 and 20 edges a wavelength): the damping is in metres,
    # not hops, up to the discretisation of the wave (2% at 10 edges)
    for n in (41, 81):
        v, f = grid(n, 1.0)
        lp = LowPass(GarmentGraph.build(v, f), length)
        uniform = np.tile([0.003, -0.01, 0.002], (len(v), 1))
        np.testing.assert_allclose(lp.apply(uniform), uniform, rtol=0, atol=1e-12)
        wavelength = 0.25
        k = 2 * np.pi / wavelength
        wave = np.zeros((len(v), 3))
        wave[:, 1] = np.cos(k * v[:, 0])   # a wave along x, constant along z: free ends, an eigenvector
        smoothed = lp.apply(wave)[:, 1]
        inner = (v[:, 0] > 0.25) & (v[:, 0] < 0.75)   # away from the sheet's rim
        ratio = smoothed[inner] @ wave[inner, 1] / (wave[inner, 1] @ wave[inner, 1])
        expected = 1.0 / (1.0 + (k * length) ** 2)
        assert ratio == pytest.approx(expected, rel=0.025)


def test_the_torch_filter_has_the_adjoint_as_its_gradient():
    v, f = grid(7, 0.3)
    lp = LowPass(GarmentGraph.build(v, f), 0.04)
    d = torch.randn(len(v), 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: lp.torch(x), (d,), eps=1e-6, atol=1e-8)
    with pytest.raises(ValueError, match="positive"):
        LowPass(GarmentGraph.build(v, f), 0.0)


def test_the_teacher_loss_with_the_filter_sees_a_rigid_offset_and_ignores_a_short_ripple():
    v, f = grid(41, 1.0)
    graph = GarmentGraph.build(v, f)
    lp = LowPass(graph, 0.05)
    x = graph.rest.double()
    offset = x + 1e-3
    whole, _ = teacher_loss(offset, x, graph, Material(), 0.0)
    low, _ = teacher_loss(offset, x, graph, Material(), 0.0, lp)
    assert float(low) == pytest.approx(float(whole), rel=1e-6)   # 1 mm everywhere: 3 units either way
    ripple = x.clone()
    ripple[:, 1] += 1e-3 * torch.cos(2 * np.pi / 0.05 * x[:, 0])   # a 5 cm ripple: the sweeps' business
    whole, _ = teacher_loss(ripple, x, graph, Material(), 0.0)
    low, _ = teacher_loss(ripple, x, graph, Material(), 0.0, lp)
    assert float(low) < 0.01 * float(whole)


def test_the_training_logs_the_coast_reference_and_trains_with_the_filter(tmp_path):
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-m", "pb4u.train", "--smoke", "--out", str(tmp_path), "--lowpass-length",
                          "0.05", "--refine", "2", "--quiet"], check=True, capture_output=True, text=True).stdout
    last = json.loads(out.strip().splitlines()[-1])["last"]
    # coast and inertial: the untrained network's and x_t + v_t's position terms against the same targets
    assert last["coast"] > 0 and last["inertial"] > 0 and np.isfinite(last["position"]) and np.isfinite(last["strain"])


def test_the_probe_prices_every_start_and_writes_its_document(tmp_path):
    tool = load_tool("lowpass_probe")
    rows = [{"set": "project", "level": 1, "vertices": 10, "start": "inertial", "frames": 3,
             "gap_0": 1.0, "gap_5": 1e-4, "gap_20": 3e-5},
            {"set": "project", "level": 1, "vertices": 10, "start": "full, search", "frames": 3,
             "gap_0": 0.9, "gap_5": 9e-5, "gap_20": 2e-5, "network_share": 2 / 3}]
    meta = {"date": "2026-12-24", "machine": "test", "command": "tools/lowpass_probe.py", "warmup": 2, "frames": 3,
            "length": 0.05, "models": {"full": "runs/x.pt"}, "rows": rows, "note": "A reading."}
    (tmp_path / "p.json").write_text(json.dumps(meta))
    assert tool.main(["--render", "--json", str(tmp_path / "p.json"), "--out", str(tmp_path / "P.md")]) == 0
    text = (tmp_path / "P.md").read_text()
    assert "| project | Lv1 | inertial | 1 | 0.0001 | 3e-05 |  |" in text
    assert "| project | Lv1 | full, search | 0.9 | 9e-05 | 2e-05 | 67% |" in text
    assert "ℓ = 0.05 m" in text and "A reading." in text and "full = `runs/x.pt`" in text
    assert "long-range error" not in text   # rows measured before the column existed
    for r, (ratio, mm) in zip(rows, ((1.0, 0.61), (2.46, 0.903))):
        r.update(long_range=ratio, long_range_mm=mm)
    (tmp_path / "p.json").write_text(json.dumps(meta))
    assert tool.main(["--render", "--json", str(tmp_path / "p.json"), "--out", str(tmp_path / "P.md")]) == 0
    text = (tmp_path / "P.md").read_text()
    assert "| project | Lv1 | full, search | 0.9 | 9e-05 | 2e-05 | 67% | 2.46 | 0.903 |" in text
    assert "| network start | long-range error | RMS mm |" in text
    assert "by sweeps" not in text   # rows measured before that search existed
    rows.append({"set": "project", "level": 1, "vertices": 10, "start": "full, by sweeps", "frames": 3, "gap_0": 1.0,
                 "gap_5": 8e-5, "gap_20": 1e-5, "network_share": 1 / 3, "long_range": 0.9, "long_range_mm": 0.5})
    (tmp_path / "p.json").write_text(json.dumps(meta))
    assert tool.main(["--render", "--json", str(tmp_path / "p.json"), "--out", str(tmp_path / "P.md")]) == 0
    text = (tmp_path / "P.md").read_text()
    assert "| project | Lv1 | full, by sweeps | 1 | 8e-05 | 1e-05 | 33% | 0.9 | 0.5 |" in text
    assert "*by sweeps*: the lower potential after 5 sweeps" in text


def test_the_start_searches_judge_by_the_start_or_by_what_the_sweeps_make_of_it():
    tool = load_tool("lowpass_probe")
    inertial, network = [1.0, 2e-4, 3e-5], [0.5, 4e-4, 6e-5]   # a lower potential, but further after the sweeps
    assert tool.takes_network(inertial, network, 0)
    assert not tool.takes_network(inertial, network, 5)
    assert tool.takes_network(network, inertial, 5) and not tool.takes_network(inertial, inertial, 5)   # ties: inertial


def test_the_projected_start_moves_only_the_vertices_within_epsilon_of_the_body_out_to_epsilon():
    from pb4u.gap import TRAINING, Frame
    tool = load_tool("lowpass_probe")
    floor = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], np.float32)   # the plane y = 0, normal +y
    faces = np.array([[0, 2, 1], [0, 3, 2]], np.int32)
    x = np.array([[0.0, -0.004, 0.0], [0.1, 0.001, 0.0], [0.2, 0.01, 0.0]], np.float32)
    frame = Frame(x, x, floor, floor, faces)
    np.testing.assert_allclose(frame.query_next.closest(x, 0.03)["normal"][0], [0, 1, 0], atol=1e-6)
    out = tool.projected(frame, x)
    eps = TRAINING["collision_epsilon"]
    np.testing.assert_allclose(out[:2, 1], [eps, eps], atol=1e-7)   # 4 mm inside and 1 mm out: both to ε
    np.testing.assert_allclose(out[2], x[2], atol=0)   # 1 cm away: untouched
    np.testing.assert_allclose(out[:, [0, 2]], x[:, [0, 2]], atol=1e-7)   # moved along the normal only
    assert tool.projected(Frame(x, x), x).tolist() == np.asarray(x, np.float64).tolist()   # free space: as it was


@pytest.mark.parametrize("rows, document", [("lowpass_probe.json", "LOWPASS_PROBE.md"),
                                            ("lowpass_probe_lv0.json", "LOWPASS_PROBE_LV0.md"),
                                            ("lowpass_probe_steady.json", "LOWPASS_PROBE_STEADY.md")])
def test_the_committed_probe_document_is_the_rendering_of_its_rows(root, tmp_path, rows, document):
    out = tmp_path / "again.md"
    assert load_tool("lowpass_probe").main(["--render", "--json", str(root / "docs" / rows), "--out", str(out)]) == 0
    assert out.read_text() == (root / "docs" / document).read_text()


def test_a_spread_output_is_the_low_passed_residual_and_cannot_be_exported(tmp_path):
    """ModelConfig.spread_length: the decoded residual goes through S_ℓ of the garment's rest mesh, so
    an untrained model is still an exact free fall and a trained one's residual is smooth; the C++
    engine does not run it, so the weight file refuses it."""
    import dataclasses

    from pb4u.features import WorldEdges
    from pb4u.model import ModelConfig, Pb4uModel
    from pb4u.weights import WeightFileError, save_weights
    v, f = grid(12, 0.3)
    graph = GarmentGraph.build(v, f)
    config = ModelConfig(latent=16, hidden_layers=1, mgn_layers=1, k_max=4)
    g = torch.tensor([0.0, -9.81, 0.0])
    x = graph.rest.clone()
    pinned = torch.zeros(graph.num_vertices, dtype=torch.bool)
    world = WorldEdges(torch.zeros(0, dtype=torch.long), torch.zeros(0, 3), torch.zeros(0, 3), torch.zeros(0, 3))
    spread = Pb4uModel(dataclasses.replace(config, spread_length=0.05))
    update = spread(graph, x, x, 1 / 30, g, Material(), 0.5, pinned, world)
    torch.testing.assert_close(update, (g * (1 / 30 * (1 / 30))).expand_as(update), rtol=0, atol=0)
    plain = Pb4uModel(config)
    torch.manual_seed(3)
    for p in plain.decoder.parameters():
        torch.nn.init.normal_(p, std=0.3)
    spread.load_state_dict(plain.state_dict())
    x = x + 0.001 * torch.randn(x.shape)
    raw = plain(graph, x, x, 1 / 30, g, Material(), 0.5, pinned, world) - g * (1 / 30 * (1 / 30))
    smooth = spread(graph, x, x, 1 / 30, g, Material(), 0.5, pinned, world) - g * (1 / 30 * (1 / 30))
    expected = LowPass(graph, 0.05).apply(raw.detach().numpy())
    np.testing.assert_allclose(smooth.detach().numpy(), expected, rtol=1e-4, atol=1e-9)
    # the residual's gradient reaches the decoder through the filter
    smooth.sum().backward()
    assert spread.decoder[-1].weight.grad.abs().sum() > 0
    with pytest.raises(WeightFileError, match="spreads its output"):
        save_weights(spread, tmp_path / "spread.h5")
    assert not (tmp_path / "spread.h5").exists()
    # a plain model's file does not carry the training-only option
    import h5py
    save_weights(plain, tmp_path / "plain.h5")
    with h5py.File(tmp_path / "plain.h5") as h5:
        assert "spread_length" not in json.loads(h5.attrs["config"]) and "config.spread_length" not in h5.attrs


def test_the_relative_loss_trains_and_logs_each_frames_remaining_share(tmp_path):
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-m", "pb4u.train", "--smoke", "--out", str(tmp_path), "--lowpass-length",
                          "0.05", "--relative-floor", "1.0", "--model-spread-length", "0.05", "--quiet"],
                         check=True, capture_output=True, text=True).stdout
    last = json.loads(out.strip().splitlines()[-1])["last"]
    # ratio: the mean over the window of each frame's position / inertial
    assert np.isfinite(last["ratio"]) and last["ratio"] >= 0 and last["inertial"] > 0


def test_the_force_feature_is_zero_in_equilibrium_and_points_where_the_forces_push():
    """features.force_feature: nothing at the rest shape at rest; a stretched sheet is pulled back
    towards its rest shape; a vertex inside the collision's ε is pushed out along the body normal;
    the same for the scene moved and moving uniformly; a model with it refuses export."""
    from pb4u.features import FORCE_SCALE, WorldEdges, force_feature
    from pb4u.model import ModelConfig, Pb4uModel
    from pb4u.weights import WeightFileError, save_weights
    v, f = grid(9, 0.2)
    graph = GarmentGraph.build(v, f)
    x = graph.rest.clone()
    none = WorldEdges.empty()
    assert float(force_feature(graph, x, x, 1 / 30, Material(), none).abs().max()) < 1e-5   # the float32 rest shape: µm
    stretched = x * 1.05
    u = force_feature(graph, stretched, stretched, 1 / 30, Material(), none)
    centre = x.mean(0)
    inward = ((centre - stretched) * u).sum(1)
    corner = int(torch.argmax((stretched - centre).norm(dim=1)))
    assert inward[corner] > 0 and float(u.abs().max()) > FORCE_SCALE   # the corner is pulled in, strongly
    offset, velocity = torch.tensor([0.3, -2.0, 1.0]), torch.tensor([0.0, -0.1, 0.02])
    moved = force_feature(graph, stretched + offset, stretched + offset - velocity, 1 / 30, Material(), none)
    torch.testing.assert_close(moved, u, rtol=1e-4, atol=5e-5)   # float32 positions 2 m out: 0.2 µm, strain 1e-5
    # the body just below vertex 0 at t+1: the vertex is 1 mm inside ε (2 mm), pushed up along +y
    world = WorldEdges(torch.tensor([0]), x[:1] - torch.tensor([0.0, 0.001, 0.0]),
                       x[:1] - torch.tensor([0.0, 0.001, 0.0]), torch.tensor([[0.0, 1.0, 0.0]]))
    pushed = force_feature(graph, x, x, 1 / 30, Material(), world)
    assert pushed[0, 1] > 1e-3 and float(pushed[0, [0, 2]].abs().max()) < 1e-5 and float(pushed[1:].abs().max()) < 1e-5
    model = Pb4uModel(ModelConfig(latent=16, hidden_layers=1, mgn_layers=1, k_max=4, force_feature=True))
    assert model.node_encoder[0].in_features == Pb4uModel(ModelConfig(latent=16, hidden_layers=1, mgn_layers=1,
                                                                      k_max=4)).node_encoder[0].in_features + 3
    with pytest.raises(WeightFileError, match="forces as a feature"):
        save_weights(model, "/nonexistent/never.h5")


def test_one_moving_scene_can_be_trained_alone(tmp_path):
    """TrainConfig.scene: the one sample it names, the overfit test's fixed material and forces but
    the body moving along its motion; a name the data lacks is refused with the names it has."""
    import subprocess
    import sys

    from pb4u.train import TrainConfig, load_sequences
    subprocess.run([sys.executable, "-m", "pb4u.train", "--smoke", "--out", str(tmp_path), "--steps", "1", "--quiet"],
                   check=True, capture_output=True)
    from pb4u.data import Dataset
    with Dataset(tmp_path / "smoke.h5") as data:
        garment, motion = data.samples[-1]
    sequences, data = load_sequences(tmp_path / "smoke.h5", False, f"{garment}:{motion}")
    data.close()
    assert len(sequences) == 1 and sequences[0].fixed and sequences[0].moving
    seq = sequences[0]
    seq.reset(np.random.default_rng(0), TrainConfig())
    seq.frame = 3
    now, after, dt = seq.bodies()
    assert not seq.still and dt == pytest.approx(1 / 30) and not np.array_equal(now, after)
    assert seq.material == Material() and not bool(seq.pinned.any())
    with pytest.raises(ValueError, match="has no sample 'nothing:here'"):
        load_sequences(tmp_path / "smoke.h5", False, "nothing:here")


def test_the_bank_fit_fits_one_frame_of_a_moving_scene(tmp_path):
    """tools/bank_fit.py: a fresh model fitted to one teacher frame of a moving scene ends far below
    the inertial prediction on it (what more frames make hard is docs/TRAINING.md's finding)."""
    import subprocess
    import sys
    subprocess.run([sys.executable, "-m", "pb4u.train", "--smoke", "--out", str(tmp_path), "--steps", "1", "--quiet"],
                   check=True, capture_output=True)
    from pb4u.data import Dataset
    with Dataset(tmp_path / "smoke.h5") as data:
        garment, motion = data.samples[-1]
    tool = load_tool("bank_fit")
    out = tmp_path / "fit.json"
    assert tool.main(["--data", str(tmp_path / "smoke.h5"), "--scene", f"{garment}:{motion}", "--frames", "1",
                      "--skip", "3", "--iterations", "150", "--latent", "16", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    rows = result["rows"]
    assert result["frames"] == 1 and result["skip"] == 3 and rows[0]["iteration"] == 0 and rows[-1]["iteration"] == 150
    assert result["inertial_mean"] > 0 and rows[-1]["median_ratio"] < 0.3 and result["best_median_ratio"] < 0.3


@pytest.mark.parametrize("parametrisation", [2, 3])
def test_a_supported_base_is_the_inertial_prediction_on_the_body_and_the_free_fall_off_it(tmp_path, parametrisation):
    """ModelConfig.supported_base: an untrained model leaves a garment that rests on the body (world
    edges on more than SUPPORT_SHARE of it) at x_t + v_t, and lets one in free space fall exactly;
    parametrisation 2's weight file keeps it and the C++ engine follows it, a body under part of
    the sheet included."""
    from pb4u.features import WorldEdges
    from pb4u.model import SUPPORT_SHARE, ModelConfig, Pb4uModel
    from pb4u.weights import save_weights
    v, f = grid(8, 0.2)
    graph = GarmentGraph.build(v, f)
    x = graph.rest.clone()
    model = Pb4uModel(ModelConfig(latent=16, hidden_layers=1, mgn_layers=1, k_max=4, parametrisation=parametrisation,
                                  supported_base=True))
    g = torch.tensor([0.0, -9.81, 0.0])
    pinned = torch.zeros(graph.num_vertices, dtype=torch.bool)
    n = graph.num_vertices
    near = torch.arange(0, n)   # every vertex has a body point within the contact radius
    below = x - torch.tensor([0.0, 0.01, 0.0])
    world = WorldEdges(near, below, below, torch.tensor([[0.0, 1.0, 0.0]]).expand(n, 3).contiguous())
    with torch.no_grad():
        on_body = model(graph, x, x, 1 / 30, g, Material(), 0.5, pinned, world)
    assert float(on_body.abs().max()) == 0.0
    free = model(graph, x, x, 1 / 30, g, Material(), 0.5, pinned, WorldEdges.empty())
    torch.testing.assert_close(free, (g * (1 / 30 * (1 / 30))).expand_as(free), rtol=0, atol=0)
    # a quarter of the piece near the body: half of SUPPORT_SHARE, half the gravity
    few = torch.arange(0, n)[: int(round(0.25 * n))]
    assert SUPPORT_SHARE == 0.5
    partly = model(graph, x, x, 1 / 30, g, Material(), 0.5, pinned,
                   WorldEdges(few, below[few], below[few], world.normal[few]))
    share = float(graph.vertex_area[few].sum() / graph.vertex_area.sum())
    torch.testing.assert_close(partly[:, 1], torch.full((n,), -9.81 / 900 * (1 - share / SUPPORT_SHARE)),
                               rtol=1e-5, atol=1e-9)
    if parametrisation != 2:
        return   # the engine runs parametrisations 1 and 2
    save_weights(model, tmp_path / "supported.h5")
    import pb4u_cpp
    from pb4u.simulate import GUARD_OFF, world_edges
    rest = np.ascontiguousarray(v, np.float32)
    sim = pb4u_cpp.Simulator(str(tmp_path / "supported.h5"), rest, f, refine=0, **GUARD_OFF)
    coast = sim.step(rest, rest, dt=1 / 30, acceleration=(0.0, -9.81, 0.0), material=pb4u_cpp.Material(), friction=0.5)
    np.testing.assert_allclose(coast, rest + np.float32(-9.81 / 900) * np.array([0, 1, 0], np.float32), rtol=0, atol=1e-7)
    # a floor 1 cm under the sheet's first 2 of 8 rows of vertices: those vertices have world edges
    floor = np.array([[-0.1, -0.01, -0.1], [0.03, -0.01, -0.1], [0.03, -0.01, 0.3], [-0.1, -0.01, 0.3]], np.float32)
    floor_faces = np.array([[0, 2, 1], [0, 3, 2]], np.int32)
    query = pb4u_cpp.BodyQuery(floor, floor_faces)
    held = sim.step(rest, rest, dt=1 / 30, acceleration=(0.0, -9.81, 0.0), material=pb4u_cpp.Material(), friction=0.5,
                    body=query, body_next=floor)
    xt = torch.as_tensor(rest)
    world, _ = world_edges(query, floor_faces, floor, floor, xt, model.config.contact_radius)
    near = set(world.vertex.tolist())
    assert 0 < len(near) < n and sim.world_edges == len(near)
    share = float(graph.vertex_area[list(near)].sum() / graph.vertex_area.sum())
    assert 0.0 < share < SUPPORT_SHARE   # a gate strictly between 0 and 1
    with torch.no_grad():
        expected = xt + model(graph, xt, xt, 1 / 30, g, Material(), 0.5, pinned, world)
    np.testing.assert_allclose(held, expected.numpy(), rtol=0, atol=1e-7)
    np.testing.assert_allclose(held[:, 1], np.float32(-9.81 / 900 * (1 - share / SUPPORT_SHARE)), rtol=1e-5)
