"""Guidance pieces that plug into a solver.

* `cfg_combine`: classifier-free guidance, eps_u + omega * (eps_c - eps_u) (paper eq. 6).
* `Guide`: anything with `gradient(x, z, k) -> dx`, the direction in which to move the plan
  (ascent on the guide's objective). Guides add; the solver turns their sum into a shift of
  the predicted noise, eps_hat - scale * sqrt(1 - alpha_bar_k) * dx (paper eq. 8).
* `RewardGuide` ascends J = sum_t R(s_t, a_t, z) (`WindowReturnGuide`: J of a model of the whole
  window, `--context.reward-arch unet`); `DynamicsGuide` descends
  zeta = sum_t ||s_{t+1} - P(s_t, a_t, z)||^2; `dual_guide` weighs them 1 : lambda.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import torch

from metadiffuser.context.models import DynamicsModel, RewardModel


def cfg_combine(out_cond: torch.Tensor, out_uncond: torch.Tensor, omega: float) -> torch.Tensor:
    """omega = 1: conditional only; omega > 1: extrapolate away from the unconditional output."""
    return out_uncond + omega * (out_cond - out_uncond)


class Guide(Protocol):
    def gradient(self, x: torch.Tensor, z: torch.Tensor | None, k: torch.Tensor) -> torch.Tensor: ...


def ascent_gradient(objective: Callable[..., torch.Tensor], x: torch.Tensor, z: torch.Tensor | None) -> torch.Tensor:
    """d/dx of sum_b objective(x, z)[b]: one backward pass (plans are independent)."""
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        (g,) = torch.autograd.grad(objective(x, z).sum(), x)
    return g


def _split_plan(x: torch.Tensor, obs_dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    return x[..., :obs_dim], x[..., obs_dim:]


class RewardGuide:
    """Raise the predicted return J(x) = sum_t R(s_t, a_t, z) of a normalised plan x[B, H, D]."""

    def __init__(self, reward: RewardModel, obs_dim: int, weight: float = 1.0):
        self.reward, self.obs_dim, self.weight = reward, obs_dim, weight

    def objective(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        s, a = _split_plan(x, self.obs_dim)
        zz = z[:, None, :].expand(-1, x.shape[1], -1)
        return self.reward(s, a, zz).sum(dim=1)

    def ascent_objective(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """What this guide climbs, per plan: weight * J."""
        return self.weight * self.objective(x, z)

    def gradient(self, x: torch.Tensor, z: torch.Tensor | None, k: torch.Tensor) -> torch.Tensor:
        return ascent_gradient(self.ascent_objective, x, z)


class WindowReturnGuide:
    """Raise J(x, z) of a model that scores the whole plan window (the appendix's U-Net half)."""

    def __init__(self, model: torch.nn.Module, weight: float = 1.0):
        self.model, self.weight = model, weight

    def objective(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.model(x, z)

    def ascent_objective(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.weight * self.objective(x, z)

    def gradient(self, x: torch.Tensor, z: torch.Tensor | None, k: torch.Tensor) -> torch.Tensor:
        return ascent_gradient(self.ascent_objective, x, z)


def return_guide(reward: RewardModel, obs_dim: int, window_return: torch.nn.Module | None = None) -> RewardGuide | WindowReturnGuide:
    """The guide (and candidate scorer) of J: sum_t R(s_t, a_t, z), or a window-return model."""
    return WindowReturnGuide(window_return) if window_return is not None else RewardGuide(reward, obs_dim)


class DynamicsGuide:
    """Lower the dynamics discrepancy zeta(x) = sum_t ||s_{t+1} - P(s_t, a_t, z)||^2."""

    def __init__(self, dynamics: DynamicsModel, obs_dim: int, weight: float = 1.0):
        self.dynamics, self.obs_dim, self.weight = dynamics, obs_dim, weight

    def objective(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """zeta per plan, [B]."""
        s, a = _split_plan(x, self.obs_dim)
        zz = z[:, None, :].expand(-1, x.shape[1] - 1, -1)
        pred = self.dynamics(s[:, :-1], a[:, :-1], zz)
        return (s[:, 1:] - pred).pow(2).sum(dim=(1, 2))

    def ascent_objective(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """What this guide climbs, per plan: -weight * zeta (it lowers zeta)."""
        return -self.weight * self.objective(x, z)

    def gradient(self, x: torch.Tensor, z: torch.Tensor | None, k: torch.Tensor) -> torch.Tensor:
        return ascent_gradient(self.ascent_objective, x, z)


class SumGuide:
    """Several guides acting together: their directions add. Guides that expose an
    `ascent_objective` are differentiated together, in one backward pass."""

    def __init__(self, guides: list[Guide]):
        self.guides = list(guides)
        self._joint = [g for g in self.guides if hasattr(g, "ascent_objective")]
        self._other = [g for g in self.guides if not hasattr(g, "ascent_objective")]

    def ascent_objective(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        terms = [g.ascent_objective(x, z) for g in self._joint]
        total = terms[0]
        for t in terms[1:]:  # in order, as sum() adds them (0 + t is t exactly)
            total = total + t
        return total

    def gradient(self, x: torch.Tensor, z: torch.Tensor | None, k: torch.Tensor) -> torch.Tensor:
        g = ascent_gradient(self.ascent_objective, x, z) if self._joint else torch.zeros_like(x)
        return g + sum((o.gradient(x, z, k) for o in self._other), torch.zeros_like(x))


def dual_guide(reward: RewardModel, dynamics: DynamicsModel, obs_dim: int, lam: float, window_return: torch.nn.Module | None = None) -> Guide:
    """The paper's dual guide: grad J - lambda * grad zeta (J from `window_return` when given)."""
    guides: list[Guide] = [return_guide(reward, obs_dim, window_return)]
    if lam != 0:
        guides.append(DynamicsGuide(dynamics, obs_dim, weight=lam))
    return SumGuide(guides)


def executed_action(plans: torch.Tensor, scores: torch.Tensor, obs_dim: int, execute: str = "best") -> tuple[torch.Tensor, torch.Tensor]:
    """The normalised first action [N, act_dim] to execute and the plan [N, H, D] kept as executed,
    from candidate plans [N, C, H, D] and their predicted returns [N, C]. The kept plan is the best-scored
    one either way; `execute` = "mean" executes the mean of every candidate's first action instead of
    the best one's (the same thing with one candidate)."""
    best = plans[torch.arange(plans.shape[0]), scores.argmax(dim=1)]
    if execute == "best":
        return best[:, 0, obs_dim:], best
    if execute == "mean":
        return plans[:, :, 0, obs_dim:].mean(dim=1), best
    raise ValueError(f"planner.execute must be 'best' or 'mean', got {execute!r}")
