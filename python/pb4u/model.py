"""The Pb4U-GNet model (REFERENCE §1–§2): encoders, K-step propagation before one update, N
MeshGraphNet layers, decoder, resolution-aware update scaling, and Euler integration with pins.

Parametrisations of the inputs and the output (`parametrisation`):
  1  the original: absolute velocities in, update = decoded · output_scale · dt² · S_i (output_scale in
     m/s²), so that a zero output is flight without gravity.
  2  the residual to the external acceleration: update = a_ext dt² + decoded · output_scale · S_i with
     output_scale in metres per frame (independent of dt), Galilean-invariant inputs and log S_i,
     log m_i among them (features.py). The decoder starts at zero, so an untrained model is an exact
     free fall, at any speed.
  3  contact-gated support: the inputs and output of 2, except that the part of the residual that
     moves a connected piece's centre of mass (its mass-weighted mean) is scaled by
     g = min(1, touching share / SUPPORT_SHARE), the share of the piece's mass with a world edge.
     A garment on the body (85% of the training shirt's mass touches at rest) is parametrisation 2;
     one that drifts off the body loses the network's net push and falls back, instead of flying on
     a bias learnt for holding it up; one in free space falls exactly, at any speed, whatever the
     network says. Weights of 2 load into 3 unchanged.

Update scaling (`scaling`): "vertex" multiplies each residual by S_i = L_i / L_base, "global" by
L̄ / L_base, "off" by 1; "observed" keeps log S_i (vertex) among the features but leaves the
residual unscaled, so that the network, not a fixed factor, decides what shrinks on a finer mesh.

Propagation variants:
  "gated"    the engine's fast path. Per-channel gates g_ij = sigmoid(W e_ij + b) come from the
             edge latents once per frame; each step aggregates s_i = Σ_j g_ij ⊙ a_j over the mesh
             (a sparse receiver×sender product, one gate per channel) and a^{k+1} = LN(γ a^k + s).
  "edge_mlp" the official per-edge message m_ij = f_m([a_j, e_ij, a_i]), s_i = Σ_j m_ij.
  "none"     no propagation block (with scaling "off": a plain MeshGraphNet).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import torch
from torch import nn

from pb4u.features import (WorldEdges, edge_features, feature_specs, force_feature, node_features, normalized_mask,
                           std_floors, width, world_features)
from pb4u.graph import GarmentGraph, propagation_steps
from pb4u.lowpass import LowPass
from pb4u.normalizer import Normalizer
from pb4u.physics import Material

ARCHITECTURE = "pb4u-gnet"


@dataclass
class ModelConfig:
    latent: int = 32                 # width of every latent vector (the shipped default: docs/BENCHMARKS.md)
    hidden_layers: int = 1           # hidden layers per MLP (Linear→ReLU blocks before the last Linear)
    mgn_layers: int = 4              # MeshGraphNet refinement layers
    k_base: int = 15                 # propagation steps at the reference resolution
    l_base: float = 0.019            # m, the reference mean edge length (the training level's)
    gamma: float = 0.9               # decay of the accumulated messages
    propagation: str = "gated"       # "gated", "edge_mlp" or "none"
    scaling: str = "vertex"          # "vertex" (S_i = L_i / L_base), "global" (L̄ / L_base), "off", or "observed"
                                     # (log S_i a feature in parametrisation 2, the update not scaled)
    fixed_k: int = 0                 # > 0: always this K ("without propagation control")
    k_max: int = 96                  # training draws K from 1..k_max; covers the finest level run (89)
    contact_radius: float = 0.03     # m, body points farther away make no world edge
    output_scale: float = 0.01       # per unit of decoder output: m per frame (parametrisation 2), m/s² (1)
    parametrisation: int = 2         # 2: residual output, invariant inputs; 1: the original (module docstring)
    refine: int = 0                  # block descent sweeps that follow the network by default (pb4u_sim --refine):
                                     # its training loop's, unless `pb4u.export --refine` set others; 0: alone
    spread_length: float = 0.0       # m; > 0 (parametrisations 2 and 3, training only so far): the residual is the
                                     # decoded field spread by S_ℓ = (M + ℓ²K)⁻¹M of the rest mesh (pb4u.lowpass), so
                                     # the network predicts local sources of a smooth displacement
    force_feature: bool = False      # parametrisations 2 and 3, training only so far: the node features also carry
                                     # the garment's own forces at the inertial prediction (features.force_feature)
    supported_base: bool = False     # parametrisations 2 and 3, training only so far: the external acceleration is
                                     # scaled by 1 − g (support_gate: g = 1 on a piece resting on the body), so that a
                                     # zero output is x_t + v_t where the body holds the garment and the free fall
                                     # where nothing does; the network no longer has to cancel gravity to hold it up

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @staticmethod
    def from_json(text: str) -> "ModelConfig":
        values = json.loads(text)
        values.setdefault("parametrisation", 1)  # written before parametrisation 2 existed
        return ModelConfig(**values)


#: the full model and the paper's three ablations, as changes to a configuration
VARIANTS = {
    "full": {},
    "no_propagation_control": {"fixed_k": -1},   # -1: fixed at k_base
    "no_update_scaling": {"scaling": "off"},
    "mgn": {"propagation": "none", "scaling": "off"},
}


def variant_config(base: ModelConfig, variant: str) -> ModelConfig:
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant '{variant}'; choose one of {', '.join(VARIANTS)}")
    changes = dict(VARIANTS[variant])
    if changes.get("fixed_k") == -1:
        changes["fixed_k"] = base.k_base
    return dataclasses.replace(base, **changes)


def mlp(inputs: int, latent: int, hidden_layers: int, outputs: int | None = None, layer_norm: bool = True) -> nn.Sequential:
    """Linear→ReLU (× hidden_layers) → Linear, with LayerNorm on the output unless disabled."""
    layers: list[nn.Module] = []
    width_in = inputs
    for _ in range(hidden_layers):
        layers += [nn.Linear(width_in, latent), nn.ReLU()]
        width_in = latent
    layers.append(nn.Linear(width_in, outputs or latent))
    if layer_norm:
        layers.append(nn.LayerNorm(outputs or latent))
    return nn.Sequential(*layers)


def scatter_sum(values: torch.Tensor, index: torch.Tensor, size: int) -> torch.Tensor:
    return values.new_zeros((size, values.shape[1])).index_add_(0, index, values)


class MeshGraphLayer(nn.Module):
    """e' = e + f_e([h_r, h_s, e]); w' = w + f_w([h_i, w]); h' = h + f_v([h, Σ e', Σ w'])."""

    def __init__(self, c: int, hidden: int):
        super().__init__()
        self.edge = mlp(3 * c, c, hidden)
        self.world = mlp(2 * c, c, hidden)
        self.node = mlp(3 * c, c, hidden)

    def forward(self, h, e, w, graph: GarmentGraph, world_vertex):
        e = e + self.edge(torch.cat([h[graph.receivers], h[graph.senders], e], 1))
        if w.shape[0]:
            w = w + self.world(torch.cat([h[world_vertex], w], 1))
        n = h.shape[0]
        h = h + self.node(torch.cat([h, scatter_sum(e, graph.receivers, n), scatter_sum(w, world_vertex, n)], 1))
        return h, e, w


class Pb4uModel(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        c, hidden = config.latent, config.hidden_layers
        node_spec, edge_spec, world_spec = feature_specs(config.parametrisation)
        if config.force_feature:
            node_spec = node_spec + (("force", 3, True),)
        floors = (lambda spec: std_floors(spec)) if config.parametrisation >= 2 else (lambda spec: None)
        self.node_normalizer = Normalizer(normalized_mask(node_spec), floors=floors(node_spec))
        self.edge_normalizer = Normalizer(normalized_mask(edge_spec), floors=floors(edge_spec))
        self.world_normalizer = Normalizer(normalized_mask(world_spec), floors=floors(world_spec))
        self.node_encoder = mlp(width(node_spec), c, hidden)
        self.edge_encoder = mlp(width(edge_spec), c, hidden)
        self.world_encoder = mlp(width(world_spec), c, hidden)
        if config.propagation == "gated":
            self.gate = nn.Linear(c, c)
        elif config.propagation == "edge_mlp":
            self.message = mlp(3 * c, c, hidden, layer_norm=False)
        elif config.propagation != "none":
            raise ValueError(f"unknown propagation '{config.propagation}'")
        if config.propagation != "none":
            self.propagation_norm = nn.LayerNorm(c)
            self.update = mlp(2 * c, c, hidden)
        if config.scaling not in SCALINGS:
            raise ValueError(f"unknown update scaling '{config.scaling}'")
        self.layers = nn.ModuleList(MeshGraphLayer(c, hidden) for _ in range(config.mgn_layers))
        self.decoder = mlp(c, c, hidden, outputs=3, layer_norm=False)
        # An untrained model predicts no update: training starts from free flight (parametrisation 2:
        # an exact free fall), not from noise.
        nn.init.zeros_(self.decoder[-1].weight)
        nn.init.zeros_(self.decoder[-1].bias)

    def set_accumulating(self, on: bool) -> None:
        for n in (self.node_normalizer, self.edge_normalizer, self.world_normalizer):
            n.accumulating = on

    def steps_for(self, graph: GarmentGraph) -> int:
        """K at inference: fixed, or from the mesh's mean edge length."""
        if self.config.propagation == "none":
            return 0
        if self.config.fixed_k > 0:
            return self.config.fixed_k
        return propagation_steps(graph.mean_edge_length, self.config.k_base, self.config.l_base)

    def update_scale(self, graph: GarmentGraph) -> torch.Tensor:
        """(V×1) the resolution-aware factor S the features see (log S, parametrisation 2); the update
        is scaled by it too, except with "observed" scaling (applied_scale)."""
        if self.config.scaling in ("vertex", "observed"):
            return (graph.vertex_edge_length / self.config.l_base)[:, None]
        if self.config.scaling == "global":
            return torch.full((graph.num_vertices, 1), graph.mean_edge_length / self.config.l_base,
                              dtype=graph.rest.dtype)
        return torch.ones((graph.num_vertices, 1), dtype=graph.rest.dtype)

    def applied_scale(self, scale: torch.Tensor) -> torch.Tensor:
        """The factor each vertex's update is multiplied by: `scale` (update_scale), or 1 where the
        scaling is only observed."""
        return torch.ones_like(scale) if self.config.scaling == "observed" else scale

    def spread(self, graph: GarmentGraph, residual: torch.Tensor) -> torch.Tensor:
        """The residual as it is applied: itself, or with `spread_length` ℓ > 0 the smooth displacement
        S_ℓ(residual) (the garment's filter factorised once and kept while the graph lives)."""
        if self.config.spread_length <= 0:
            return residual
        return self.per_graph("spread", graph, lambda: LowPass(graph, self.config.spread_length)).torch(residual)

    def per_graph(self, name: str, graph: GarmentGraph, make):
        """`make()`, made once for each garment graph and kept while the graph lives."""
        cache = self.__dict__.setdefault("_per_graph", {})
        kept = cache.get((name, id(graph)))
        if kept is None or kept[0] is not graph:
            kept = cache[(name, id(graph))] = (graph, make())
        return kept[1]

    def propagate(self, h0, e, graph: GarmentGraph, steps: int, trace: dict | None = None) -> torch.Tensor:
        a = h0
        n = h0.shape[0]
        if self.config.propagation == "gated":
            gates = torch.sigmoid(self.gate(e))  # once per frame: e is fixed during propagation
            if trace is not None:
                trace["gates"] = gates
            for _ in range(steps):
                a = self.propagation_norm(self.config.gamma * a + scatter_sum(gates * a[graph.senders], graph.receivers, n))
        else:
            for _ in range(steps):
                m = self.message(torch.cat([a[graph.senders], e, a[graph.receivers]], 1))
                a = self.propagation_norm(self.config.gamma * a + scatter_sum(m, graph.receivers, n))
        if trace is not None:
            trace["propagated"] = a
        return self.update(torch.cat([h0, a], 1))

    def forward(self, graph: GarmentGraph, x_t, x_prev, dt: float, acceleration, material: Material, friction: float,
                pinned: torch.Tensor, world: WorldEdges, steps: int | None = None, trace: dict | None = None) -> torch.Tensor:
        """(V×3) per-frame update a: v_{t+1} = (x_t − x_{t−1}) + a. With `trace`, each stage's result
        is recorded into it under the names the C++ engine's trace uses."""
        steps = self.steps_for(graph) if steps is None else steps
        p = self.config.parametrisation
        scale = self.update_scale(graph)
        nf = node_features(graph, x_t, x_prev, dt, acceleration, material, friction, pinned, p, scale)
        if self.config.force_feature:
            double = self.per_graph("double", graph, lambda: graph.to(torch.float64))
            nf = torch.cat([nf, force_feature(double, x_t, x_prev, dt, material, world).to(nf.dtype)], 1)
        ef = edge_features(graph, x_t, dt, material, x_prev, p)
        wf = world_features(x_t, world, dt, x_prev, p)
        h = self.node_encoder(self.node_normalizer(nf))
        e = self.edge_encoder(self.edge_normalizer(ef))
        w = self.world_encoder(self.world_normalizer(wf))
        if trace is not None:
            trace.update(node_features=nf, edge_features=ef, world_features=wf, world_vertex=world.vertex[:, None],
                         node_latent=h, edge_latent=e, world_latent=w)
        if self.config.propagation != "none":
            h = self.propagate(h, e, graph, steps, trace)
            if trace is not None:
                trace["updated"] = h
        for i, layer in enumerate(self.layers):
            h, e, w = layer(h, e, w, graph, world.vertex)
            if trace is not None:
                trace.update({f"mgn.{i}.node": h, f"mgn.{i}.edge": e, f"mgn.{i}.world": w})
        decoded = self.decoder(h)
        scale = self.applied_scale(scale)
        if p in (2, 3):
            external = (acceleration.to(x_t.dtype) * (dt * dt)).expand(x_t.shape[0], 3)
            residual = self.spread(graph, (decoded * self.config.output_scale) * scale.to(x_t.dtype))
            gate = support_gate(world, graph, x_t) if p == 3 or self.config.supported_base else None
            if self.config.supported_base:
                external = (1.0 - gate) * external
            update = external + residual
            if p == 3:
                update = update - (1.0 - gate) * piece_mean(residual, graph)
        else:
            update = decoded * (self.config.output_scale * dt * dt) * scale
        if trace is not None:
            trace.update(decoded=decoded, update=update)
        return update


#: the update scalings (ModelConfig.scaling)
SCALINGS = ("vertex", "global", "off", "observed")

#: parametrisation 3: the share of a piece's mass that must touch the body for the network's full net push
SUPPORT_SHARE = 0.5


def support_gate(world: WorldEdges, graph: GarmentGraph, x_t: torch.Tensor) -> torch.Tensor:
    """(V×1) g = min(1, touching share / SUPPORT_SHARE) of each vertex's piece: the share of the piece's
    area with a world edge (a body point within the contact radius)."""
    touching = torch.zeros(x_t.shape[0], 1, dtype=x_t.dtype)
    if world.vertex.numel():
        touching[world.vertex] = 1.0
    return (piece_mean(touching, graph) / SUPPORT_SHARE).clamp(max=1.0)


def piece_mean(r: torch.Tensor, graph: GarmentGraph) -> torch.Tensor:
    """(V×C) the vertex-area-weighted mean of r (V×C) over each vertex's connected piece, per vertex (a
    piece of zero area has mean zero). Summed in double, so that the result is the same in any order."""
    w = graph.vertex_area.double()[:, None]
    n = int(graph.num_pieces)
    total = torch.zeros(n, r.shape[1], dtype=torch.float64).index_add_(0, graph.piece, w * r.double())
    mass = torch.zeros(n, 1, dtype=torch.float64).index_add_(0, graph.piece, w)
    mean = torch.where(mass > 0, total / mass.clamp_min(1e-300), torch.zeros_like(total))
    return mean[graph.piece].to(r.dtype)


def integrate(x_t, x_prev, update, pinned: torch.Tensor | None = None, pin_targets: torch.Tensor | None = None):
    """Forward Euler in per-frame units: v_{t+1} = v_t + a, x_{t+1} = x_t + v_{t+1}; pins take their targets."""
    x_next = x_t + (x_t - x_prev) + update
    if pinned is not None and pin_targets is not None and bool(pinned.any()):
        x_next = torch.where(pinned[:, None], pin_targets, x_next)
    return x_next
