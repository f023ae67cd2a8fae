"""The Gaussian diffusion process over plans: forward noising, posterior, training loss.

Index convention: k = 0..K-1, with alpha_bar[k] = prod_{i<=k} (1 - beta_i); x_k ~ q(x_k | x_0)
and alpha_bar[-1] := 1. The model predicts either x_0 or the noise epsilon; `split` turns its
output into both, so solvers and guides never care which.

State pinning uses a dense mask (1 where a value is given, e.g. the current state): the noisy
input gets the clean value there, and those entries are left out of the loss.
"""

from __future__ import annotations

import torch

from metadiffuser.diffusion.schedule import make_betas
from metadiffuser.nn.noise_model import NoiseModel


def pin(x: torch.Tensor, values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """x where mask == 0, values where mask == 1 (mask broadcasts against x)."""
    return x * (1 - mask) + values * mask


class GaussianDiffusion:
    """Schedule-derived quantities and the maths that uses them; holds no network."""

    def __init__(self, n_steps: int, schedule: str = "cosine", predict_epsilon: bool = False):
        betas = make_betas(schedule, n_steps)
        self.K = n_steps
        self.schedule = schedule
        self.predict_epsilon = predict_epsilon
        alphas = 1 - betas
        ab = torch.cumprod(alphas, 0)
        ab_prev = torch.cat([torch.ones(1, dtype=ab.dtype), ab[:-1]])
        self.betas = betas.float()
        self.alphas = alphas.float()
        self.alpha_bar = ab.float()
        self.alpha_bar_prev = ab_prev.float()
        # q(x_{k-1} | x_k, x_0) = N(c0 * x_0 + ck * x_k, var)
        self.post_var = (betas * (1 - ab_prev) / (1 - ab)).float()
        self.post_c0 = (betas * ab_prev.sqrt() / (1 - ab)).float()
        self.post_ck = ((1 - ab_prev) * alphas.sqrt() / (1 - ab)).float()

    @staticmethod
    def _at(v: torch.Tensor, k: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        return v.to(x.device)[k].reshape(-1, *([1] * (x.dim() - 1)))

    def q_sample(self, x0: torch.Tensor, k: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        ab = self._at(self.alpha_bar, k, x0)
        return ab.sqrt() * x0 + (1 - ab).sqrt() * noise

    def posterior(self, x0: torch.Tensor, xk: torch.Tensor, k: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and variance of q(x_{k-1} | x_k, x_0)."""
        mean = self._at(self.post_c0, k, xk) * x0 + self._at(self.post_ck, k, xk) * xk
        return mean, self._at(self.post_var, k, xk)

    def x0_from_eps(self, xk: torch.Tensor, k: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        ab = self._at(self.alpha_bar, k, xk)
        return (xk - (1 - ab).sqrt() * eps) / ab.sqrt()

    def eps_from_x0(self, xk: torch.Tensor, k: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
        ab = self._at(self.alpha_bar, k, xk)
        return (xk - ab.sqrt() * x0) / (1 - ab).sqrt()

    def snr(self) -> torch.Tensor:
        """[K] signal-to-noise ratio alpha_bar / (1 - alpha_bar) of each step."""
        return self.alpha_bar / (1 - self.alpha_bar)

    def step_weights(self, weighting: str, gamma: float = 5.0) -> torch.Tensor:
        """[K] loss weight of each step k for this parameterisation, at most 1. min_snr: the weight that
        makes the loss min(SNR_k, gamma) x ||eps - eps_hat||^2 / SNR_k in epsilon terms (Hang et al. 2023),
        i.e. min(SNR_k, gamma) / gamma on an x0 target and min(SNR_k, gamma) / SNR_k on an eps target."""
        if weighting == "uniform":
            return torch.ones(self.K)
        if weighting != "min_snr":
            raise ValueError(f"unknown loss weighting {weighting!r}; choose 'uniform' or 'min_snr'")
        if gamma <= 0:
            raise ValueError(f"min-SNR gamma must be > 0, got {gamma}")
        snr = self.snr().double()
        capped = snr.clamp(max=gamma)
        return (capped / snr if self.predict_epsilon else capped / gamma).float()

    def split(self, out: torch.Tensor, xk: torch.Tensor, k: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(x0_hat, eps_hat) from a model output of either parameterisation."""
        if self.predict_epsilon:
            return self.x0_from_eps(xk, k, out), out
        return out, self.eps_from_x0(xk, k, out)

    def loss(
        self,
        model: NoiseModel,
        x0: torch.Tensor,
        z: torch.Tensor | None,
        keep: torch.Tensor | None,
        mask: torch.Tensor,
        weights: torch.Tensor,
        generator: torch.Generator | None = None,
        step_weights: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Weighted L2 between the model output and its target (x0 or eps), pinned entries excluded;
        `step_weights` [K] (from `step_weights`) scales each sample by the weight of its drawn k."""
        B = x0.shape[0]
        k = torch.randint(0, self.K, (B,), device=x0.device, generator=generator)
        noise = torch.randn(x0.shape, device=x0.device, generator=generator)
        xk = pin(self.q_sample(x0, k, noise), x0, mask)
        out = model(xk, k, z, keep)
        target = noise if self.predict_epsilon else x0
        w = (weights * (1 - mask)).expand_as(x0)
        err = (out - target).pow(2) * w
        if step_weights is not None:
            err = err * self._at(step_weights, k, x0)
        return err.sum() / w.sum()
