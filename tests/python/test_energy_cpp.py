"""The C++ energy against the torch losses (pb4u.physics), in double precision: every term within
1e-6 relative on a deformed garment with body contact, friction and wind."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import pb4u_cpp
from pb4u._paths import asset_path
from pb4u.graph import GarmentGraph
from pb4u.physics import TERMS, Contact, LossConfig, Material, bending_energy, energy_terms, hinge_fade


@pytest.fixture(scope="module")
def scene():
    g = pb4u_cpp.load_mesh(str(asset_path("shirt.obj")))
    b = pb4u_cpp.load_mesh(str(asset_path("body.obj")))
    return (np.ascontiguousarray(g.vertices, np.float32), np.asarray(g.faces, np.int32),
            np.ascontiguousarray(b.vertices, np.float32), np.asarray(b.faces, np.int32))


def test_every_term_matches_torch(scene):
    rest, faces, bv, bf = scene
    rng = np.random.default_rng(3)
    x_t = (rest + rng.normal(0, 3e-3, rest.shape)).astype(np.float32)
    v_t = rng.normal(0, 2e-3, rest.shape).astype(np.float32)
    x = (x_t + v_t + rng.normal(0, 2e-3, rest.shape)).astype(np.float32)
    query = pb4u_cpp.BodyQuery(bv, bf)
    near_next = query.closest(x, 0.03)
    near_now = query.closest(x_t, 0.03)
    motion = rng.normal(0, 1e-3, rest.shape).astype(np.float32) * (near_now["face"] >= 0)[:, None]
    material = Material(mu=30000.0, lam=40000.0, bending=2e-5, density=0.25)
    acc = np.array([0.3, -9.81, 0.1])
    config = LossConfig(collision_weight=5e4, collision_epsilon=2e-3, friction=0.4)
    graph = GarmentGraph.build(rest, faces, dtype=torch.float64)
    d = lambda a: torch.as_tensor(np.asarray(a, np.float64))
    c_next = Contact(point=d(near_next["point"]), normal=d(near_next["normal"]), active=torch.as_tensor(near_next["face"] >= 0))
    c_now = Contact(point=d(near_now["point"]), normal=d(near_now["normal"]), active=torch.as_tensor(near_now["face"] >= 0),
                    body_motion=d(motion))
    expected = energy_terms(d(x), d(x_t), d(v_t), graph, material, 1 / 30, d(acc), config, c_next, c_now)
    m = pb4u_cpp.Material()
    m.mu, m.lambda_, m.bending, m.density = material.mu, material.lam, material.bending, material.density
    got = pb4u_cpp.Energy(rest, faces).terms(
        x, x_t, v_t, material=m, dt=1 / 30, acceleration=tuple(acc), collision_weight=5e4, collision_epsilon=2e-3,
        friction=0.4,
        contact_next={"point": near_next["point"], "normal": near_next["normal"], "active": near_next["face"] >= 0},
        contact_t={"point": near_now["point"], "normal": near_now["normal"], "active": near_now["face"] >= 0,
                   "body_motion": motion})
    for term in TERMS:
        e = float(expected[term])
        assert e != 0.0, term
        assert abs(got[term] - e) <= 1e-6 * abs(e), f"{term}: C++ {got[term]!r}, torch {e!r}"


def test_no_body_means_no_contact_terms(scene):
    rest, faces, *_ = scene
    terms = pb4u_cpp.Energy(rest, faces).terms(rest, rest, np.zeros_like(rest))
    assert terms["collision"] == 0.0 and terms["friction"] == 0.0
    assert abs(terms["stretching"]) < 1e-12 and abs(terms["bending"]) < 1e-12 and terms["inertia"] == 0.0


def test_faded_bending_matches_torch(scene):
    """Squeezed to a fifth of its width, many of the shirt's faces drop below a quarter of their rest area
    and their hinges' bending fades (physics.hinge_fade, Energy::hinge_fade): the two energies agree
    there too, and the fade lowers the bending below its unfaded value."""
    rest, faces, *_ = scene
    rng = np.random.default_rng(5)
    x = (rest + rng.normal(0, 3e-3, rest.shape)).astype(np.float32)
    x[:, 0] = (x[:, 0] - x[:, 0].mean()) * 0.2
    graph = GarmentGraph.build(rest, faces, dtype=torch.float64)
    d = torch.as_tensor(np.asarray(x, np.float64))
    fade = hinge_fade(d, graph)
    assert float((fade < 1).double().mean()) > 0.2
    material = Material(bending=2e-5)
    expected = float(bending_energy(d, graph, material))
    m = pb4u_cpp.Material()
    m.bending = material.bending
    got = pb4u_cpp.Energy(rest, faces).terms(x, x, np.zeros_like(x), material=m)["bending"]
    assert abs(got - expected) <= 1e-6 * abs(expected), (got, expected)
    graph.hinge_fade = torch.full_like(graph.hinge_fade, 1e30)   # every r ≥ 1: no fade
    unfaded = float(bending_energy(d, graph, material))
    assert expected < 0.9 * unfaded
