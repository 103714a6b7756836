"""The six physics terms: zero at rest, invariant under rigid motion, gradients against finite
differences, totals, and consistent under mesh refinement."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import pb4u_cpp
from pb4u.graph import GarmentGraph, propagation_steps
from pb4u.simulate import world_edges
from test_mesh import grid
from pb4u.physics import (TERMS, Contact, LossConfig, Material, bending_energy, energy_terms, stretching_energy,
                          total)

MATERIAL = Material()


@pytest.fixture(autouse=True)
def double_precision():
    """These tests run in float64; the default goes back afterwards, for the other modules."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(previous)


def sheet(n: int, size: float = 0.4):
    vertices, faces = grid(n, size)
    return vertices.astype(np.float64), faces


def bend(v: np.ndarray, radius: float) -> np.ndarray:
    """Rolls the sheet around a cylinder along z (no stretch)."""
    angle = v[:, 0] / radius
    return np.stack([radius * np.sin(angle), radius * (1 - np.cos(angle)), v[:, 2]], 1)


def rotation(seed: int) -> torch.Tensor:
    q, _ = torch.linalg.qr(torch.as_tensor(np.random.default_rng(seed).normal(size=(3, 3))))
    return q * torch.sign(torch.det(q))


@pytest.fixture(scope="module")
def graph():
    v, f = sheet(6)
    return GarmentGraph.build(v, f, dtype=torch.float64)


def test_zero_at_rest(graph):
    x = graph.rest.clone()
    v = torch.zeros_like(x)
    terms = energy_terms(x, x, v, graph, MATERIAL, 1 / 30, torch.tensor([0.0, -9.81, 0.0]))
    for name in ("stretching", "bending", "gravity", "inertia", "collision", "friction"):
        assert abs(float(terms[name])) < 1e-12, name


def test_stretching_matches_the_formula_for_a_uniform_stretch(graph):
    strain = 0.05
    x = graph.rest * torch.tensor([1.0 + strain, 1.0, 1.0])
    g = strain + 0.5 * strain ** 2  # Green strain along x
    psi = MATERIAL.mu * g ** 2 + 0.5 * MATERIAL.lam * g ** 2
    expected = float(graph.face_areas.sum()) * 4.7e-4 * psi
    assert float(stretching_energy(x, graph, MATERIAL)) == pytest.approx(expected, rel=1e-10)


def test_rigid_motion_invariance(graph):
    rng = np.random.default_rng(3)
    x = graph.rest + torch.as_tensor(rng.normal(scale=0.01, size=graph.rest.shape))
    moved = x @ rotation(5).T + torch.tensor([0.3, -1.0, 2.0])
    for energy in (stretching_energy, bending_energy):
        assert float(energy(moved, graph, MATERIAL)) == pytest.approx(float(energy(x, graph, MATERIAL)), rel=1e-9)


def test_gradients_match_finite_differences(graph):
    rng = np.random.default_rng(4)
    x_t = graph.rest + torch.as_tensor(rng.normal(scale=0.005, size=graph.rest.shape))
    v_t = torch.as_tensor(rng.normal(scale=0.002, size=graph.rest.shape))
    n = graph.num_vertices
    # a body plane below part of the sheet: some vertices penetrate, some slide on it
    contact = Contact(point=torch.stack([x_t[:, 0], torch.full((n,), 0.001), x_t[:, 2]], 1),
                      normal=torch.tensor([0.0, 1.0, 0.0]).expand(n, 3).clone(), active=torch.ones(n, dtype=torch.bool),
                      body_motion=torch.as_tensor(rng.normal(scale=0.001, size=(n, 3))))
    config = LossConfig(collision_epsilon=0.004, friction_radius=0.02)
    for name in TERMS:
        def energy(x):
            terms = energy_terms(x, x_t, v_t, graph, MATERIAL, 1 / 30, torch.tensor([0.5, -9.81, 0.0]),
                                 LossConfig(**{**config.__dict__, "terms": (name,)}), contact, contact)
            return terms[name]
        x0 = (x_t + v_t + torch.as_tensor(rng.normal(scale=0.003, size=graph.rest.shape))).requires_grad_()
        assert torch.autograd.gradcheck(energy, (x0,), eps=1e-7, atol=1e-5, rtol=1e-4), name


def test_totals_sum_the_terms(graph):
    rng = np.random.default_rng(5)
    x = graph.rest + torch.as_tensor(rng.normal(scale=0.01, size=graph.rest.shape))
    terms = energy_terms(x, graph.rest, torch.zeros_like(x), graph, MATERIAL, 1 / 30, torch.tensor([0, -9.81, 0.0]))
    assert set(terms) == set(TERMS)
    assert float(total(terms)) == pytest.approx(sum(float(t) for t in terms.values()), rel=1e-12)


def test_refinement_consistency():
    """The same deformed sheet at two resolutions has the same energies within a few percent."""
    coarse, fine = (GarmentGraph.build(*sheet(n), dtype=torch.float64) for n in (16, 32))
    results = []
    for g in (coarse, fine):
        rest = g.rest.numpy()
        bent = torch.as_tensor(bend(rest, 0.25))
        stretched = torch.as_tensor(bend(rest * np.array([1.04, 1.0, 1.02]), 0.25))
        drop = g.rest + torch.tensor([0.0, -0.01, 0.0])
        results.append({
            "stretching": float(stretching_energy(stretched, g, MATERIAL)),
            "bending": float(bending_energy(bent, g, MATERIAL)),
            **{k: float(v) for k, v in energy_terms(drop, g.rest, torch.zeros_like(drop), g, MATERIAL, 1 / 30,
                                                      torch.tensor([0, -9.81, 0.0]),
                                                      LossConfig(terms=("gravity", "inertia"))).items()}})
    for name in results[0]:
        assert results[1][name] == pytest.approx(results[0][name], rel=0.05), name  # "a few percent"
    assert results[0]["bending"] > 0.0 and results[0]["stretching"] > 0.0


def test_collision_and_friction_with_a_real_body():
    body = pb4u_cpp.load_mesh(__import__("pb4u").asset_path("body.obj"))
    query = pb4u_cpp.BodyQuery(body.vertices, body.faces)
    shirt = pb4u_cpp.load_mesh(__import__("pb4u").asset_path("shirt.obj"))
    x = torch.as_tensor(np.array(shirt.vertices), dtype=torch.float64)
    _, contact = world_edges(query, np.asarray(body.faces), np.asarray(body.vertices), np.asarray(body.vertices), x, 0.05)
    inside = x - 0.02 * contact.normal * contact.active[:, None]  # everything in contact pushed 2 cm in
    config = LossConfig(collision_weight=1.0, collision_epsilon=1e-3)
    g = GarmentGraph.build(shirt.vertices, shirt.faces, dtype=torch.float64)
    terms = energy_terms(inside, x, torch.zeros_like(x), g, MATERIAL, 1 / 30, torch.zeros(3), config, contact, contact)
    assert float(terms["collision"]) > 0.0
    clean = energy_terms(x + 0.0, x, torch.zeros_like(x), g, MATERIAL, 1 / 30, torch.zeros(3), config, contact, contact)
    assert float(clean["friction"]) == 0.0  # no slip relative to a static body


def test_propagation_steps():
    assert propagation_steps(0.01, 15, 0.015) == 22
    assert propagation_steps(0.006, 15, 0.015) == 37
    assert propagation_steps(1.0, 15, 0.015) == 1
