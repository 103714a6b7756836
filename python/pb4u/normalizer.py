"""Running z-score normalisation whose statistics are model state (MeshGraphNets' Normalizer):
accumulated over the first steps of training (pb4u.train's normalizer_steps; an optional cap on
the rows counted), std floor 1e-8. Columns
not marked for normalisation pass through unchanged. The float32 `mean` and `std` buffers are what
the forward pass uses and what the weight file stores."""
from __future__ import annotations

import torch
from torch import nn


class Normalizer(nn.Module):
    def __init__(self, mask: torch.Tensor, max_accumulations: float = float("inf"), std_epsilon: float = 1e-8,
                 floors: torch.Tensor | None = None):
        """`floors` (optional, one per column): the smallest std a column gets, so that a column that
        was constant in training (dt, gravity) does not scale a different value at inference by 1e8."""
        super().__init__()
        n = mask.shape[0]
        self.floors = None if floors is None else floors.double()
        self.register_buffer("mask", mask.clone())
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("total", torch.zeros(n, dtype=torch.float64))
        self.register_buffer("total_squares", torch.zeros(n, dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(n))
        self.register_buffer("std", torch.ones(n))
        self.max_accumulations = max_accumulations
        self.std_epsilon = std_epsilon
        self.accumulating = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.accumulating and self.count < self.max_accumulations and x.shape[0] > 0:
            self.accumulate(x)
            # copies: a later call updates the buffers in place, while a graph through several
            # frames (an unrolled loss) still needs these values for its backward pass
            return (x - self.mean.to(x.dtype).clone()) / self.std.to(x.dtype).clone()
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)

    @torch.no_grad()
    def accumulate(self, x: torch.Tensor) -> None:
        self.count += x.shape[0]
        self.total += x.detach().double().sum(0)
        self.total_squares += x.detach().double().pow(2).sum(0)
        mean = self.total / self.count
        std = torch.sqrt((self.total_squares / self.count - mean.pow(2)).clamp_min(0.0)).clamp_min(self.std_epsilon)
        if self.floors is not None:
            std = torch.maximum(std, self.floors)
        self.mean.copy_(torch.where(self.mask, mean, torch.zeros_like(mean)).float())
        self.std.copy_(torch.where(self.mask, std, torch.ones_like(std)).float())

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # Checkpoints written before `mean`/`std` were buffers carry only the accumulators.
        if prefix + "mean" not in state_dict and prefix + "total" in state_dict:
            count = state_dict[prefix + "count"].clamp_min(1.0)
            mean = state_dict[prefix + "total"] / count
            var = (state_dict[prefix + "total_squares"] / count - mean.pow(2)).clamp_min(0.0)
            std = torch.sqrt(var).clamp_min(self.std_epsilon)
            seen = state_dict[prefix + "count"] > 0
            mask = state_dict[prefix + "mask"]
            state_dict[prefix + "mean"] = torch.where(mask & seen, mean, torch.zeros_like(mean)).float()
            state_dict[prefix + "std"] = torch.where(mask & seen, std, torch.ones_like(std)).float()
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @torch.no_grad()
    def set_statistics(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        self.mean.copy_(mean)
        self.std.copy_(std)
