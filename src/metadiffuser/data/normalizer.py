"""Per-dimension Gaussian normaliser, fitted on training-task data only.

A dimension whose spread is (near) zero keeps unit scale instead of dividing by ~0: the bug
that made earlier planners emit NaNs on constant state dimensions.
"""

from __future__ import annotations

import numpy as np
import torch

MIN_STD = 1e-4


class Normalizer:
    def __init__(self, mean: np.ndarray, std: np.ndarray):
        mean = np.asarray(mean, dtype=np.float32).reshape(-1)
        std = np.asarray(std, dtype=np.float32).reshape(-1)
        if mean.shape != std.shape:
            raise ValueError(f"normaliser mean {mean.shape} and std {std.shape} differ in shape")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std))):
            raise ValueError("normaliser statistics contain NaN/inf")
        self.mean = mean
        self.std = np.where(std < MIN_STD, 1.0, std).astype(np.float32)

    @classmethod
    def fit(cls, x: np.ndarray) -> "Normalizer":
        x = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1])
        if len(x) == 0:
            raise ValueError("cannot fit a normaliser on no data")
        return cls(x.mean(0), x.std(0))

    @property
    def dim(self) -> int:
        return len(self.mean)

    def _stats(self, x):
        if isinstance(x, torch.Tensor):
            return torch.as_tensor(self.mean, device=x.device, dtype=x.dtype), torch.as_tensor(self.std, device=x.device, dtype=x.dtype)
        return self.mean, self.std

    def normalize(self, x):
        m, s = self._stats(x)
        return (x - m) / s

    def unnormalize(self, x):
        m, s = self._stats(x)
        return x * s + m

    def state_dict(self, prefix: str) -> dict[str, torch.Tensor]:
        return {f"{prefix}.mean": torch.from_numpy(self.mean.copy()), f"{prefix}.std": torch.from_numpy(self.std.copy())}

    @classmethod
    def from_state_dict(cls, tensors: dict[str, torch.Tensor], prefix: str) -> "Normalizer":
        return cls(tensors[f"{prefix}.mean"].numpy(), tensors[f"{prefix}.std"].numpy())


class TrajectoryNormalizers:
    """The three normalisers the pipeline shares: states, actions, rewards."""

    def __init__(self, obs: Normalizer, act: Normalizer, rew: Normalizer):
        self.obs, self.act, self.rew = obs, act, rew

    @classmethod
    def fit(cls, observations: np.ndarray, actions: np.ndarray, rewards: np.ndarray) -> "TrajectoryNormalizers":
        return cls(Normalizer.fit(observations), Normalizer.fit(actions), Normalizer.fit(np.asarray(rewards).reshape(-1, 1)))

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {**self.obs.state_dict("norm.obs"), **self.act.state_dict("norm.act"), **self.rew.state_dict("norm.rew")}

    @classmethod
    def from_state_dict(cls, tensors: dict[str, torch.Tensor]) -> "TrajectoryNormalizers":
        return cls(*(Normalizer.from_state_dict(tensors, f"norm.{k}") for k in ("obs", "act", "rew")))
