"""tools/scaling_probe.py: the four ways of turning a trained network's residual into the update
are what they say, and the document lists every row."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from conftest import load_tool

from pb4u.gap import Frame
from pb4u.graph import GarmentGraph
from pb4u.model import ModelConfig, Pb4uModel


@pytest.fixture(scope="module")
def probe():
    return load_tool("scaling_probe")


def test_outputs(probe):
    from pb4u.assets.garments import make_garment
    v, f, _ = make_garment("tshirt", 600)
    graph = GarmentGraph.build(v, f)
    config = ModelConfig(latent=16, hidden_layers=1, mgn_layers=1, k_max=8)
    torch.manual_seed(3)
    vertex = Pb4uModel(config)
    with torch.no_grad():
        for p in vertex.parameters():
            p.add_(0.1 * torch.randn_like(p))
    observed = Pb4uModel(dataclasses.replace(config, scaling="observed"))
    observed.load_state_dict(vertex.state_dict())
    rng = np.random.default_rng(0)
    x_t = (v + rng.normal(0, 1e-3, v.shape)).astype(np.float32)
    frame = Frame(x_t, x_t - 1e-3)
    dt = 1 / 30
    out = probe.network_step(vertex, graph, frame, dt)
    assert set(out) == set(probe.OUTPUTS)
    np.testing.assert_array_equal(out["as trained"], out["vertex"])
    np.testing.assert_allclose(probe.network_step(observed, graph, frame, dt)["as trained"], out["off"], atol=1e-6)
    # centred: the off residual's mean kept, its deviation scaled as vertex scales it
    s = (graph.vertex_edge_length / config.l_base).numpy()[:, None]
    base = 2 * frame.x_t - frame.x_prev + np.array([0.0, -9.81, 0.0]) * dt * dt
    r_off, r_centred = out["off"] - base, out["centred"] - base
    w = graph.vertex_area.numpy()[:, None]
    mean = (w * r_off).sum(0) / w.sum()
    np.testing.assert_allclose(r_centred, mean + s * (r_off - mean), atol=1e-6)
    assert not np.allclose(out["off"], out["vertex"])


def test_document_lists_every_row(probe, tmp_path):
    rows = [{"set": "project", "level": lv, "vertices": 10, "model": "m", "output": o, "sweeps": sw,
             "relative_gap": 0.1 * lv, "frames": 3}
            for lv in (1, 4) for o in probe.OUTPUTS for sw in (0, 20)]
    meta = {"date": "2026-12-23", "machine": "x", "command": "tools/scaling_probe.py", "warmup": 2, "frames": 3,
            "rows": rows, "note": "a reading"}
    path = tmp_path / "p.md"
    probe.write_markdown(meta, path)
    text = path.read_text()
    assert "## the network alone" in text and "followed by 20 block descent sweeps" in text
    assert text.count("| project | m |") == 2 * len(probe.OUTPUTS) and "a reading" in text


def test_refinement_starts_from_the_lower_potential(probe):
    """The sweeps after a step far worse than coasting start from the inertial prediction, as
    pb4u_sim --refine's start search does; after a good step they go on from it."""
    from pb4u.assets.garments import make_garment
    from pb4u.gap import BlockDescentMethod
    v, f, _ = make_garment("tshirt", 600)
    v = np.ascontiguousarray(v, np.float32)
    solver = BlockDescentMethod("sweeps", v, f, 2)
    frame = Frame(v, v)
    coasting = frame.x_t + frame.v_t
    bad = (coasting + np.random.default_rng(1).normal(0, 0.01, v.shape)).astype(np.float32)
    np.testing.assert_array_equal(probe.refine(solver, frame, 1 / 30, bad),
                                  probe.refine(solver, frame, 1 / 30, coasting))
    fallen = (coasting + np.array([0.0, -9.81, 0.0]) / 900).astype(np.float32)   # the exact free fall
    np.testing.assert_allclose(probe.refine(solver, frame, 1 / 30, fallen), fallen, atol=1e-6)
