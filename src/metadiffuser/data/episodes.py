"""In-memory episodes and per-task datasets, with the checks every loader runs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metadiffuser.envs.base import Task

QUALITIES = ("expert", "medium", "random")


class DatasetError(ValueError):
    """A dataset is missing, malformed or does not belong to the expected family."""


@dataclass
class Episode:
    """One trajectory: observations has one more row than actions (the final state)."""

    observations: np.ndarray  # [T+1, obs_dim]
    actions: np.ndarray  # [T, act_dim]
    rewards: np.ndarray  # [T]
    terminations: np.ndarray  # [T] bool
    truncations: np.ndarray  # [T] bool

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def episode_return(self) -> float:
        return float(np.sum(self.rewards))

    def validate(self, obs_dim: int, act_dim: int, where: str = "episode") -> None:
        T = len(self.actions)
        shapes = {
            "observations": (self.observations.shape, (T + 1, obs_dim)),
            "actions": (self.actions.shape, (T, act_dim)),
            "rewards": (self.rewards.shape, (T,)),
            "terminations": (self.terminations.shape, (T,)),
            "truncations": (self.truncations.shape, (T,)),
        }
        if T == 0:
            raise DatasetError(f"{where}: empty episode")
        if T == 1:
            raise DatasetError(f"{where}: a one-step episode (no window of two transitions fits; drop it or merge it)")
        for name in ("observations", "actions", "rewards"):
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or not np.issubdtype(arr.dtype, np.floating):
                kind = arr.dtype if isinstance(arr, np.ndarray) else type(arr).__name__
                raise DatasetError(f"{where}: {name} must be a float array, got {kind}")
        for name in ("terminations", "truncations"):
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.dtype != bool:
                raise DatasetError(f"{where}: {name} must be a bool array, got {getattr(arr, 'dtype', type(arr).__name__)}")
        for name, (got, want) in shapes.items():
            if tuple(got) != want:
                raise DatasetError(f"{where}: {name} has shape {tuple(got)}, expected {want}")
        for name in ("observations", "actions", "rewards"):
            arr = getattr(self, name)
            if not np.all(np.isfinite(arr)):
                bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
                raise DatasetError(f"{where}: {name} contains {bad} NaN/inf values")


@dataclass
class TaskDataset:
    """All episodes of one task at one data quality."""

    task: Task
    quality: str
    episodes: list[Episode]

    @property
    def mean_return(self) -> float:
        return float(np.mean([e.episode_return for e in self.episodes]))

    @property
    def n_steps(self) -> int:
        return int(sum(len(e) for e in self.episodes))

    def validate(self, obs_dim: int, act_dim: int) -> None:
        if self.quality not in QUALITIES:
            raise DatasetError(f"unknown data quality {self.quality!r}; expected one of {QUALITIES}")
        if not self.episodes:
            raise DatasetError(f"task {self.task.index} ({self.quality}): dataset has no episodes")
        for i, ep in enumerate(self.episodes):
            ep.validate(obs_dim, act_dim, where=f"task {self.task.index} ({self.quality}) episode {i}")
