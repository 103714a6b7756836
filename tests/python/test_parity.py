"""The C++ engine against the torch reference, same weights and inputs: every stage of a step within
1e-5 relative, positions after one step within 1e-5 m at Lv1–Lv4, after 50 frames within 1e-3 m;
both propagation variants, K from the formula and forced, per-vertex / global / no scaling, with
and without a body, with pins; both parametrisations (model.py), and the external acceleration
held by the body's support."""
from __future__ import annotations

import dataclasses
import zlib

import numpy as np
import pytest
import torch

import pb4u_cpp
from pb4u._paths import asset_path
from pb4u.graph import GarmentGraph
from pb4u.model import ModelConfig, Pb4uModel, integrate, variant_config
from pb4u.physics import Material
from pb4u.simulate import GUARD_OFF, SceneState, rollout, world_edges
from pb4u.weights import load_weights, save_weights

STAGE_TOLERANCE = 1e-5      # relative: max |c − t| / max |t|
STEP_TOLERANCE = 1e-5       # m, positions after one step
ROLLOUT_TOLERANCE = 1e-3    # m, positions after 50 frames
LEVELS = (1, 2, 3, 4)


@pytest.fixture(scope="module", autouse=True)
def threads():
    before_torch, before_cpp = torch.get_num_threads(), pb4u_cpp.num_threads()
    torch.set_num_threads(2)
    pb4u_cpp.set_num_threads(2)
    yield
    torch.set_num_threads(before_torch)
    pb4u_cpp.set_num_threads(before_cpp)


@pytest.fixture(scope="module")
def garments(tshirt_levels):
    """The t-shirt at the four resolution levels (docs/ASSET_LEVELS.md)."""
    return {level: (np.ascontiguousarray(tshirt_levels[level][0], np.float32),
                    np.asarray(tshirt_levels[level][1], np.int32)) for level in LEVELS}


def random_model(tmp_path_factory, name: str, decoder_scale: float = 1.0, **changes) -> tuple[Pb4uModel, str]:
    """A model of the given configuration with random weights and normaliser statistics (the
    decoder too, which training starts at zero), written to a weight file. `decoder_scale` < 1
    gives gentle updates, for rollouts whose trajectories do not amplify rounding differences."""
    config = dataclasses.replace(ModelConfig(latent=32, hidden_layers=1, mgn_layers=2, l_base=0.0208), **changes)
    torch.manual_seed(zlib.crc32(name.encode()))   # stable across processes (str hashes are not)
    model = Pb4uModel(config)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.15 * torch.randn_like(p))
        for norm in (model.node_normalizer, model.edge_normalizer, model.world_normalizer):
            n = norm.mean.shape[0]
            mean = torch.where(norm.mask, 0.01 * torch.randn(n), torch.zeros(n))
            std = torch.where(norm.mask, 0.05 + 0.5 * torch.rand(n), torch.ones(n))
            norm.set_statistics(mean, std)
        model.decoder[-1].weight.mul_(decoder_scale)
        model.decoder[-1].bias.mul_(decoder_scale)
    path = tmp_path_factory.mktemp("weights") / f"{name}.h5"
    save_weights(model.eval(), path)
    reloaded, _ = load_weights(path)
    return reloaded.eval(), str(path)


VARIANTS = {
    # name: (configuration changes, forced K or 0, with body, with pins)
    "gated_vertex_body_pins": ({}, 0, True, True),
    "gated_global_forced_k": ({"scaling": "global"}, 7, False, False),
    "edge_mlp_vertex_body": ({"propagation": "edge_mlp"}, 0, True, False),
    "edge_mlp_off_forced_k_pins": ({"propagation": "edge_mlp", "scaling": "off"}, 5, False, True),
    "fixed_k_body": ({"fixed_k": 15}, 0, True, False),
    "gated_observed_body": ({"scaling": "observed"}, 0, True, False),
    "mgn_body": ({"propagation": "none", "scaling": "off"}, 0, True, False),
    # the external acceleration held by the body's support (ModelConfig.supported_base)
    "supported_base_body": ({"supported_base": True}, 0, True, False),
    "supported_base_free_pins": ({"supported_base": True}, 0, False, True),
    # the original parametrisation (absolute velocities in, acceleration units out), still read
    "p1_gated_vertex_body_pins": ({"parametrisation": 1, "output_scale": 9.81}, 0, True, True),
    "p1_edge_mlp_global": ({"parametrisation": 1, "output_scale": 9.81, "propagation": "edge_mlp",
                            "scaling": "global"}, 0, False, False),
}
#: gentle models for 50-frame rollouts (decoder scaled by 0.01, so that rounding differences are not
#: amplified by the dynamics): (configuration changes, with pins)
ROLLOUT_MODELS = {
    "gentle_gated": ({}, False),
    "gentle_edge_mlp_pins": ({"propagation": "edge_mlp"}, True),
    "gentle_global_pins": ({"scaling": "global"}, True),
}


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    out = {name: random_model(tmp_path_factory, name, **changes) for name, (changes, *_rest) in VARIANTS.items()}
    for name, (changes, _) in ROLLOUT_MODELS.items():
        out[name] = random_model(tmp_path_factory, name, decoder_scale=0.01, **changes)
    shipped, _ = load_weights(asset_path("pb4u_default.h5"))
    out["default"] = (shipped.eval(), str(asset_path("pb4u_default.h5")))
    return out


def start_state(rest: np.ndarray, seed: int = 0):
    rng = np.random.default_rng(seed)
    x_t = (rest + rng.normal(0.0, 2e-3, rest.shape)).astype(np.float32)
    x_prev = (x_t - rng.normal(0.0, 1e-3, rest.shape)).astype(np.float32)
    return x_t, x_prev


def pin_mask(rest: np.ndarray) -> np.ndarray:
    """The top 5% of the garment (shoulders) pinned."""
    return rest[:, 1] >= np.quantile(rest[:, 1], 0.95)


def compare(trace_cpp: dict, trace_torch: dict) -> dict[str, float]:
    errors = {}
    assert set(trace_cpp) <= set(trace_torch), f"stages only in C++: {set(trace_cpp) - set(trace_torch)}"
    for name, c in trace_cpp.items():
        t = trace_torch[name].detach().double().numpy()
        assert c.shape == t.shape, f"{name}: C++ {c.shape}, torch {t.shape}"
        if c.size == 0:
            errors[name] = 0.0
            continue
        errors[name] = float(np.abs(c - t).max() / max(np.abs(t).max(), 1e-30))
    return errors


def one_step(model, weights, rest, faces, body, forced_k, with_body, with_pins):
    x_t, x_prev = start_state(rest)
    graph = GarmentGraph.build(rest, faces)
    sim = pb4u_cpp.Simulator(weights, rest, faces, k=forced_k, refine=0, **GUARD_OFF)  # numbers, not stability
    assert sim.k == (forced_k or model.steps_for(graph))
    pinned = pin_mask(rest) if with_pins else np.zeros(len(rest), bool)
    targets = (rest + np.float32(0.001)).astype(np.float32)
    if with_pins:
        sim.set_pins(pinned, targets)
    kwargs = {}
    bv, bf = body
    body_next = (bv + np.array([0.0, 0.002, 0.001], np.float32)).astype(np.float32)
    query = pb4u_cpp.BodyQuery(bv, bf) if with_body else None
    if with_body:
        kwargs = {"body": query, "body_next": body_next}
    material = pb4u_cpp.Material()
    material.mu, material.bending = 30000.0, 1e-5
    sim.set_trace(True)
    out = sim.step(x_t, x_prev, dt=1 / 30, acceleration=(0.5, -9.81, 0.2), material=material, friction=0.3, **kwargs)
    trace_cpp = sim.trace
    trace_torch: dict = {}
    xt, xp = torch.as_tensor(x_t), torch.as_tensor(x_prev)
    with torch.no_grad():
        if with_body:
            world, _ = world_edges(query, bf, bv, body_next, xt, model.config.contact_radius)
        else:
            from pb4u.features import WorldEdges
            world = WorldEdges.empty()
        update = model(graph, xt, xp, 1 / 30, torch.tensor([0.5, -9.81, 0.2]), Material(mu=30000.0, bending=1e-5),
                       0.3, torch.as_tensor(pinned), world, steps=forced_k or None, trace=trace_torch)
        x_next = integrate(xt, xp, update, torch.as_tensor(pinned), torch.as_tensor(targets))
    trace_torch["positions"] = x_next
    return sim, out, x_next.numpy(), trace_cpp, trace_torch


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize("variant", ["default", *VARIANTS])
def test_every_stage_matches_torch(variant, level, models, garments, body):
    model, weights = models[variant]
    changes, forced_k, with_body, with_pins = VARIANTS.get(variant, ({}, 0, True, False))
    rest, faces = garments[level]
    sim, out, expected, trace_cpp, trace_torch = one_step(model, weights, rest, faces, body, forced_k, with_body,
                                                          with_pins)
    expected_stages = {"node_features", "edge_features", "node_latent", "edge_latent", "decoded", "update", "positions"}
    if model.config.propagation != "none":
        expected_stages |= {"propagated", "updated"}
    if model.config.propagation == "gated":
        expected_stages.add("gates")
    assert expected_stages <= set(trace_cpp)
    errors = compare(trace_cpp, trace_torch)
    worst = max(errors, key=errors.get)
    assert errors[worst] < STAGE_TOLERANCE, f"{worst}: relative error {errors[worst]:.2e} (all: {errors})"
    assert np.abs(out - expected).max() < STEP_TOLERANCE
    if with_body:
        assert sim.world_edges > 0
        np.testing.assert_array_equal(trace_cpp["world_vertex"][:, 0], trace_torch["world_vertex"][:, 0].numpy())
    else:
        assert sim.world_edges == 0 and "contact" not in sim.timings
    if with_pins:
        mask = pin_mask(rest)
        np.testing.assert_array_equal(out[mask], (rest + np.float32(0.001))[mask])


def moving_body(body, frames: int) -> np.ndarray:
    """The body sliding forwards 3 mm per frame and swaying sideways."""
    bv, _ = body
    t = np.arange(frames + 1, dtype=np.float32)[:, None, None]
    shift = np.concatenate([0.004 * np.sin(0.2 * t), 0.0 * t, 0.003 * t], axis=2)
    return np.ascontiguousarray(bv[None] + shift, np.float32)


@pytest.mark.parametrize("level,variant", [*((level, "gentle_gated") for level in LEVELS),
                                           (1, "gentle_edge_mlp_pins"), (3, "gentle_global_pins")])
def test_fifty_frames_match_torch(level, variant, models, garments, body):
    model, weights = models[variant]
    rest, faces = garments[level]
    frames = 50
    body_frames = moving_body(body, frames)
    with_pins = ROLLOUT_MODELS[variant][1]
    pinned = pin_mask(rest) if with_pins else None
    scene = SceneState(graph=GarmentGraph.build(rest, faces), body_frames=body_frames, body_faces=body[1],
                       pinned=None if pinned is None else torch.as_tensor(pinned))
    expected = rollout(model, scene, frames, losses=None, limits=None)["positions"].numpy()
    sim = pb4u_cpp.Simulator(weights, rest, faces, refine=0, **GUARD_OFF)
    if with_pins:
        sim.set_pins(pinned, rest)
    got = sim.rollout(rest, frames, body_frames=body_frames, body_faces=body[1])
    assert got["positions"].shape == expected.shape
    assert np.isfinite(got["positions"]).all()
    error = np.abs(got["positions"] - expected).max(axis=(1, 2))
    assert error[1] < STEP_TOLERANCE
    print(f"Lv{level} {variant}: deviation after 50 frames {error[-1]:.2e} m")
    assert error[-1] < ROLLOUT_TOLERANCE, f"largest deviation per frame: {error.round(6)}"
    # the garment moved: this is not a comparison of two still meshes
    assert np.abs(expected[-1] - expected[0]).max() > 0.01


def test_bad_arrays_name_the_argument(models, garments):
    model, weights = models["default"]
    rest, faces = garments[1]
    sim = pb4u_cpp.Simulator(weights, rest, faces, refine=0)
    x = rest.copy()
    with pytest.raises(ValueError, match=r"x_t must be float32.*float64"):
        sim.step(x.astype(np.float64), x)
    with pytest.raises(ValueError, match=r"x_prev must be .*shape \(10, 3\)"):
        sim.step(x, x[:10])
    with pytest.raises(ValueError, match="not C-contiguous"):
        sim.step(np.asfortranarray(x), x)
    with pytest.raises(ValueError, match="body_next"):
        sim.step(x, x, body=pb4u_cpp.BodyQuery(rest, faces))
    with pytest.raises(pb4u_cpp.Error, match="time step"):
        sim.step(x, x, dt=0.0)
    out = np.empty_like(x)
    assert sim.step(x, x, out=out) is out
