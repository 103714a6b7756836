"""The shipped default weights: they load in torch and in C++, reproduce the training checkpoint
they came from exactly, and step the shipped garment to finite positions."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import pb4u
import pb4u_cpp
from pb4u.features import WorldEdges
from pb4u.graph import GarmentGraph
from pb4u.physics import Material
from pb4u.weights import load_weights, model_from_checkpoint

DEFAULT = pb4u.asset_path("pb4u_default.h5")


def step(model, graph):
    x = graph.rest.clone()
    prev = x - torch.tensor([0.0, 0.002, 0.0])
    return model(graph, x, prev, 1 / 30, torch.tensor([0.0, -9.81, 0.0]), Material(), 0.5,
                 torch.zeros(graph.num_vertices, dtype=torch.bool), WorldEdges.empty())


def test_default_weights_load_in_torch_and_cpp():
    model, training = load_weights(DEFAULT)
    assert training.get("steps", 0) > 0
    cpp = pb4u_cpp.load_weights(DEFAULT)
    assert cpp.config.latent == model.config.latent and cpp.config.k_max >= 89
    for name, p in model.named_parameters():
        np.testing.assert_array_equal(cpp.tensor(name), p.detach().numpy())


def test_default_weights_reproduce_their_checkpoint():
    model, training = load_weights(DEFAULT)
    checkpoint = pb4u.repo_root() / training["checkpoint"] if pb4u.repo_root() else None
    if checkpoint is None or not Path(checkpoint).exists():
        pytest.skip("the training checkpoint is not in this checkout")
    reference, state = model_from_checkpoint(checkpoint)
    if "trained_scaling" in training:   # exported with another update scaling (pb4u.export --scaling)
        assert reference.config.scaling == training["trained_scaling"]
        reference.config.scaling = model.config.scaling
    if state["step"] != training["steps"]:
        pytest.skip(f"the checkpoint has moved on (step {state['step']}, weights from step {training['steps']})")
    shirt = pb4u_cpp.load_mesh(pb4u.asset_path("shirt.obj"))
    graph = GarmentGraph.build(shirt.vertices, shirt.faces)
    with torch.no_grad():
        assert torch.equal(step(model, graph), step(reference, graph))
        assert torch.isfinite(step(model, graph)).all()
