"""Noise schedules: beta_k for k = 0..K-1 and the derived alpha-bar products."""

from __future__ import annotations

import math

import torch


def cosine_alpha_bar(t: torch.Tensor, s: float = 0.008) -> torch.Tensor:
    """Nichol & Dhariwal's f(t)/f(0) with f(t) = cos^2(((t + s)/(1 + s)) * pi/2), t in [0, 1]."""
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    f0 = math.cos(s / (1 + s) * math.pi / 2) ** 2
    return f / f0


def cosine_betas(K: int, s: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    t = torch.arange(K + 1, dtype=torch.float64) / K
    ab = cosine_alpha_bar(t, s)
    return (1 - ab[1:] / ab[:-1]).clamp(max=max_beta)


def linear_betas(K: int, beta_start: float = 1e-4, beta_end: float = 2e-2) -> torch.Tensor:
    """DDPM's linear schedule, rescaled so that any K spans the same noise range as K = 1000."""
    scale = 1000.0 / K
    return torch.linspace(beta_start * scale, min(beta_end * scale, 0.999), K, dtype=torch.float64)


def make_betas(name: str, K: int) -> torch.Tensor:
    if K < 1:
        raise ValueError(f"number of diffusion steps must be >= 1, got {K}")
    if name == "cosine":
        return cosine_betas(K)
    if name == "linear":
        return linear_betas(K)
    raise ValueError(f"unknown noise schedule {name!r}; choose 'cosine' or 'linear'")
