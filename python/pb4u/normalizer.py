"""Running z-score normalisation whose statistics are model state (MeshGraphNets' Normalizer):
accumulated during the warm-up of training, capped at 1e6 accumulations, std floor 1e-8. Columns
not marked for normalisation pass through unchanged."""
from __future__ import annotations

import torch
from torch import nn


class Normalizer(nn.Module):
    def __init__(self, mask: torch.Tensor, max_accumulations: float = 1e6, std_epsilon: float = 1e-8):
        super().__init__()
        self.register_buffer("mask", mask.clone())
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("total", torch.zeros(mask.shape[0], dtype=torch.float64))
        self.register_buffer("total_squares", torch.zeros(mask.shape[0], dtype=torch.float64))
        self.max_accumulations = max_accumulations
        self.std_epsilon = std_epsilon
        self.accumulating = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.accumulating and self.count < self.max_accumulations and x.shape[0] > 0:
            with torch.no_grad():
                self.count += x.shape[0]
                self.total += x.detach().double().sum(0)
                self.total_squares += x.detach().double().pow(2).sum(0)
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)

    @property
    def mean(self) -> torch.Tensor:
        m = self.total / self.count.clamp_min(1.0)
        return torch.where(self.mask, m, torch.zeros_like(m))

    @property
    def std(self) -> torch.Tensor:
        n = self.count.clamp_min(1.0)
        var = (self.total_squares / n - (self.total / n).pow(2)).clamp_min(0.0)
        s = torch.sqrt(var).clamp_min(self.std_epsilon)
        s = torch.where(self.count > 0, s, torch.ones_like(s))
        return torch.where(self.mask, s, torch.ones_like(s))
