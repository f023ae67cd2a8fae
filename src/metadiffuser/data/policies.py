"""Behaviour policies that produce the offline data: expert, medium and random.

A policy maps a batch of observations of one task to actions in the env's normalised
action box [-1, 1]^act_dim. Stochastic policies draw from the `rng` they are given, so a
collection seed fixes the data.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from metadiffuser.envs.base import Task


class Policy(Protocol):
    def __call__(self, obs: np.ndarray, task: Task, rng: np.random.Generator) -> np.ndarray: ...


class ExpertPolicy:
    """The family's oracle, given the ground-truth task parameters, plus optional Gaussian
    action noise (std in normalised action units): a little noise spreads the expert data over
    the states a planner drifts into, as a stochastic SAC expert's data would."""

    def __init__(
        self,
        expert_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
        noise_std: float = 0.0,
        noisy_fn: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
    ):
        """`noisy_fn(obs, params, noise, action)` (a family's `noisy_expert_action`) says where the
        noise enters; without it the noise is added to the expert's action."""
        self.expert_fn, self.noisy_fn = expert_fn, noisy_fn
        self.noise_std = float(noise_std)

    def __call__(self, obs: np.ndarray, task: Task, rng: np.random.Generator) -> np.ndarray:
        a = self.expert_fn(obs, task.params)
        if self.noise_std <= 0:
            return np.clip(a, -1.0, 1.0)
        noise = self.noise_std * rng.standard_normal(a.shape)
        if self.noisy_fn is not None:
            return self.noisy_fn(obs, task.params, noise, a)
        return np.clip(a + noise, -1.0, 1.0)


class RandomPolicy:
    """Uniform actions on [-1, 1]^act_dim."""

    def __init__(self, act_dim: int):
        self.act_dim = act_dim

    def __call__(self, obs: np.ndarray, task: Task, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=(*np.shape(obs)[:-1], self.act_dim))


class MixturePolicy:
    """Each step, act like `first` with probability 1 - p and like `second` with probability p.

    With first = expert and second = random this is the *medium* policy: `p` is chosen so that
    its return is about halfway between the random and the expert return (see `data/collect.py`).
    """

    def __init__(self, first: Policy, second: Policy, p: float):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"mixture probability must be in [0, 1], got {p}")
        self.first, self.second, self.p = first, second, float(p)

    def __call__(self, obs: np.ndarray, task: Task, rng: np.random.Generator) -> np.ndarray:
        a1 = self.first(obs, task, rng)
        a2 = self.second(obs, task, rng)
        pick = rng.random(size=(*np.shape(obs)[:-1], 1)) < self.p
        return np.where(pick, a2, a1)
