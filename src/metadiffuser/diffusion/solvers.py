"""Reverse-process solvers: DDPM (ancestral), DDIM (with eta) and DPM-Solver++(2M), with guides plugged in.

`sample` runs one reverse chain. `denoise_fn(x, k)` gives the network output (already
combined by classifier-free guidance); the solver converts it to (x0_hat, eps_hat), lets the
guide shift eps_hat (paper eq. 8), and takes the step. The pinned entries (mask == 1) are
written back after every step, never into the predicted noise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from metadiffuser.diffusion.guidance import Guide
from metadiffuser.diffusion.process import GaussianDiffusion, pin

SOLVERS = ("ddpm", "ddim", "dpm++2m")


@dataclass(frozen=True)
class SolverOptions:
    solver: str = "ddpm"
    sample_steps: int | None = None  # DDIM / DPM-Solver++: number of steps (None = all K); DDPM always uses K
    eta: float = 0.0  # DDIM stochasticity (0 = deterministic)
    temperature: float = 1.0  # scale of the sampling noise (Decision Diffuser's hard-coded 0.5, made explicit)
    clip_denoised: float | None = None  # clamp x0_hat to [-c, c] (normalised units)
    guide_scale: float = 0.0
    guide_on: str = "x0"  # evaluate the guide on the current x0 estimate ("x0") or on the noisy x_k ("xk")
    t_stopgrad: int = 0  # no guidance for the last t_stopgrad diffusion steps (k < t_stopgrad)
    # "eps": paper eq. 8, eps_hat -= scale * sqrt(1 - alpha_bar_k) * g (x0 moves by scale * (1 - ab)/sqrt(ab) * g,
    # which vanishes in the last steps, and is capped at scale * g in the first: `guided_eps`); "x0": x0_hat +=
    # scale * g at every guided step
    guide_space: str = "eps"
    # DPM-Solver++(2M): take the last step (into k = 0) at first order when the chain has fewer than
    # LOWER_ORDER_FINAL_BELOW steps, as the reference implementation does (its `lower_order_final`)
    lower_order_final: bool = False

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; choose from {SOLVERS}")
        if self.guide_space not in ("eps", "x0"):
            raise ValueError(f"guide_space must be 'eps' or 'x0', got {self.guide_space!r}")
        if self.guide_on not in ("x0", "xk"):
            raise ValueError(f"guide_on must be 'x0' or 'xk', got {self.guide_on!r}")


def timesteps(diffusion: GaussianDiffusion, opts: SolverOptions, k_start: int | None = None) -> list[int]:
    """Descending diffusion indices the solver visits, starting at `k_start` (default K - 1).

    A warm start (k_start < K - 1) visits the same grid's indices below k_start, with the
    fraction of `sample_steps` that falls there (at least one)."""
    K = diffusion.K
    top = K - 1 if k_start is None else int(k_start)
    if not 0 <= top <= K - 1:
        raise ValueError(f"k_start must be in [0, {K - 1}], got {k_start}")
    if opts.solver == "ddpm" or opts.sample_steps is None or opts.sample_steps >= K:
        return list(range(top, -1, -1))
    if opts.sample_steps < 1:
        raise ValueError(f"sample_steps must be >= 1, got {opts.sample_steps}")
    n = max(1, round(opts.sample_steps * (top + 1) / K))
    ks = torch.linspace(top, 0, n).round().long().tolist() if n > 1 else [top]
    return sorted(set(ks), reverse=True)


def randn_on(shape: torch.Size, device: torch.device, generator: torch.Generator | None) -> torch.Tensor:
    """Standard normal noise from `generator` (drawn on its device, then moved), so a CPU-seeded
    generator also drives sampling on a GPU."""
    if generator is None or generator.device == device:
        return torch.randn(shape, device=device, generator=generator)
    return torch.randn(shape, device=generator.device, generator=generator).to(device)


LOWER_ORDER_FINAL_BELOW = 15  # the reference implementation's threshold for `lower_order_final`
GUIDE_MAX_X0_GAIN = 1.0  # the eps-space guide moves x0 by at most guide_scale x this x the gradient


def guided_eps(eps: torch.Tensor, g: torch.Tensor, ab: torch.Tensor, scale: float) -> torch.Tensor:
    """Paper eq. 8, eps - scale * sqrt(1 - ab) * g, bounded where ab is tiny.

    The shift moves x0 = (x - sqrt(1 - ab) eps) / sqrt(ab) by scale * (1 - ab) / sqrt(ab) * g: ~400 x
    scale x g at the top step of a cosine schedule (ab ~ 6e-6), which `clip_denoised` then turns into a
    fixed push whatever the scale. That gain is capped at GUIDE_MAX_X0_GAIN, which leaves eq. 8 exact
    wherever (1 - ab) / sqrt(ab) <= 1 (ab >= 0.38: the low-noise half of the chain)."""
    gain = (1 - ab) / ab.sqrt()
    damp = torch.clamp(GUIDE_MAX_X0_GAIN / gain, max=1.0)
    return eps - scale * damp * (1 - ab).sqrt() * g


def _log_snr_half(ab: torch.Tensor) -> torch.Tensor:
    """lambda = log(alpha / sigma) with alpha = sqrt(ab), sigma = sqrt(1 - ab)."""
    return 0.5 * (torch.log(ab) - torch.log1p(-ab))


def dpm_solver_2m_step(
    x: torch.Tensor, x0: torch.Tensor, x0_prev: torch.Tensor | None, h_prev: torch.Tensor | None, ab_t: torch.Tensor, ab_next: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """One DPM-Solver++(2M) step (Lu et al. 2022, data-prediction form) from ab_t to ab_next:

        x_next = (sigma_next / sigma_t) x - alpha_next (e^{-h} - 1) D,   h = lambda_next - lambda_t
        D = x0                                            (first step)
        D = (1 + 1/(2r)) x0 - 1/(2r) x0_prev, r = h_prev / h   (afterwards)

    Returns x_next and h (the next step's h_prev)."""
    h = _log_snr_half(ab_next) - _log_snr_half(ab_t)
    if x0_prev is None or h_prev is None:
        d = x0
    else:
        r = h_prev / h
        d = (1 + 1 / (2 * r)) * x0 - (1 / (2 * r)) * x0_prev
    ratio = ((1 - ab_next) / (1 - ab_t)).sqrt()
    return ratio * x - ab_next.sqrt() * torch.expm1(-h) * d, h


def sample(
    denoise_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    diffusion: GaussianDiffusion,
    cond: torch.Tensor,
    mask: torch.Tensor,
    opts: SolverOptions,
    guide: Guide | None = None,
    z: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    x_init: torch.Tensor | None = None,
    k_start: int | None = None,
) -> torch.Tensor:
    """x0 of shape cond.shape, pinned to `cond` where `mask` is 1.

    `x_init` is the starting x at level `k_start` (default: pure noise at K - 1); a warm start
    passes a previous plan re-noised to an intermediate level."""
    device = cond.device
    x = x_init if x_init is not None else randn_on(cond.shape, device, generator)
    x = pin(x, cond, mask)
    ks = timesteps(diffusion, opts, k_start)
    ab = diffusion.alpha_bar.to(device)
    free = 1 - mask
    x0_prev, h_prev = None, None  # DPM-Solver++(2M) keeps the previous data prediction
    for i, k in enumerate(ks):
        kt = torch.full((x.shape[0],), k, device=device, dtype=torch.long)
        x0, eps = diffusion.split(denoise_fn(x, kt), x, kt)
        if guide is not None and opts.guide_scale != 0 and k >= opts.t_stopgrad:
            target = pin(x0 if opts.guide_on == "x0" else x, cond, mask)
            g = guide.gradient(target, z, kt) * free
            if opts.guide_space == "eps":
                eps = guided_eps(eps, g, ab[k], opts.guide_scale)
                x0 = diffusion.x0_from_eps(x, kt, eps)
            else:
                x0 = x0 + opts.guide_scale * g
                eps = diffusion.eps_from_x0(x, kt, x0)
        if opts.clip_denoised is not None:
            x0 = x0.clamp(-opts.clip_denoised, opts.clip_denoised)
            eps = diffusion.eps_from_x0(x, kt, x0)
        x0 = pin(x0, cond, mask)
        k_next = ks[i + 1] if i + 1 < len(ks) else -1
        if k_next < 0:
            return x0
        noise = randn_on(x.shape, device, generator)
        if opts.solver == "ddpm":
            mean, var = diffusion.posterior(x0, x, kt)
            x = mean + opts.temperature * var.sqrt() * noise
        elif opts.solver == "ddim":
            ab_next = ab[k_next]
            sigma = opts.eta * ((1 - ab_next) / (1 - ab[k]) * (1 - ab[k] / ab_next)).clamp(min=0).sqrt()
            x = ab_next.sqrt() * x0 + (1 - ab_next - sigma**2).clamp(min=0).sqrt() * eps + opts.temperature * sigma * noise
        else:
            if opts.lower_order_final and i == len(ks) - 2 and len(ks) < LOWER_ORDER_FINAL_BELOW:
                x0_prev = None  # the last step at first order (DDIM's)
            x, h_prev = dpm_solver_2m_step(x, x0, x0_prev, h_prev, ab[k], ab[k_next])
            x0_prev = x0
        x = pin(x, cond, mask)
    return x
