"""Turn per-task datasets into the normalised arrays the trainers sample from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from metadiffuser.data.episodes import TaskDataset
from metadiffuser.data.normalizer import TrajectoryNormalizers
from metadiffuser.data.windows import absorbing_transitions, context_window_index, plan_window_index, transitions


def fit_normalizers(datasets: list[TaskDataset]) -> TrajectoryNormalizers:
    """Statistics of the given (training-task) datasets only: test data never leaks in."""
    eps = [e for ds in datasets for e in ds.episodes]
    return TrajectoryNormalizers.fit(
        np.concatenate([e.observations for e in eps]), np.concatenate([e.actions for e in eps]), np.concatenate([e.rewards for e in eps])
    )


def normalize_transitions(tr: np.ndarray, norms: TrajectoryNormalizers, obs_dim: int, act_dim: int) -> np.ndarray:
    """Rows (s, a, r, s') -> normalised rows, any leading shape."""
    o, a = obs_dim, act_dim
    s = norms.obs.normalize(tr[..., :o])
    act = norms.act.normalize(tr[..., o : o + a])
    r = norms.rew.normalize(tr[..., o + a : o + a + 1])
    s2 = norms.obs.normalize(tr[..., o + a + 1 :])
    return np.concatenate([s, act, r, s2], axis=-1).astype(np.float32)


def normalize_plans(x: np.ndarray, norms: TrajectoryNormalizers, obs_dim: int) -> np.ndarray:
    return np.concatenate([norms.obs.normalize(x[..., :obs_dim]), norms.act.normalize(x[..., obs_dim:])], axis=-1).astype(np.float32)


@dataclass
class Ragged:
    """Per-task arrays stored flat, with offsets, so a batch over tasks is one gather."""

    flat: torch.Tensor
    offsets: torch.Tensor
    counts: torch.Tensor

    @classmethod
    def from_list(cls, arrays: list[np.ndarray]) -> "Ragged":
        counts = torch.tensor([len(a) for a in arrays])
        if (counts == 0).any():
            raise ValueError("a task has no samples of the required length")
        offsets = torch.cat([torch.zeros(1, dtype=torch.long), counts.cumsum(0)[:-1]])
        return cls(torch.from_numpy(np.concatenate(arrays)), offsets, counts)

    @property
    def n_tasks(self) -> int:
        return len(self.counts)

    def group(self, i: int) -> torch.Tensor:
        """All rows of group (task) i."""
        start = int(self.offsets[i])
        return self.flat[start : start + int(self.counts[i])]

    def sample(self, tasks: torch.Tensor, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """[len(tasks), n, ...]: n random rows of each listed task."""
        u = torch.rand(len(tasks), n, generator=generator)
        idx = self.offsets[tasks][:, None] + (u * self.counts[tasks][:, None]).long()
        return self.flat[idx]


@dataclass
class Windows:
    """Per-group windows of `length` rows, cut when sampled: the groups' rows stored flat once, with
    the row where each window starts, instead of every window materialised (H times the rows:
    Meta-World's 400k-transition datasets took 5.7 GB that way). Samples like `Ragged` of the
    materialised windows, draw for draw, so runs are the same either way."""

    rows: torch.Tensor  # [N, D]
    index: Ragged  # per group, the row of each window's first step
    length: int

    @classmethod
    def from_index_list(cls, groups: list[tuple[np.ndarray, np.ndarray]], length: int) -> "Windows":
        """`groups`: per group, (rows, starts) as windows.plan_window_index / context_window_index give."""
        row_offsets = np.cumsum([0] + [len(rows) for rows, _ in groups[:-1]])
        index = Ragged.from_list([(starts + off).astype(np.int64) for (_, starts), off in zip(groups, row_offsets)])
        rows = torch.from_numpy(np.ascontiguousarray(np.concatenate([rows for rows, _ in groups])))
        return cls(rows, index, length)

    @property
    def n_tasks(self) -> int:
        return self.index.n_tasks

    @property
    def counts(self) -> torch.Tensor:
        return self.index.counts

    def _cut(self, starts: torch.Tensor) -> torch.Tensor:
        return self.rows[starts[..., None] + torch.arange(self.length)]

    def group(self, i: int) -> torch.Tensor:
        """All windows of group (task) i, [count, length, D]."""
        return self._cut(self.index.group(i))

    def sample(self, tasks: torch.Tensor, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """[len(tasks), n, length, D]: n random windows of each listed task (Ragged's draw of starts)."""
        return self._cut(self.index.sample(tasks, n, generator))


def context_arrays(datasets_per_task: list[list[TaskDataset]], norms, h: int, obs_dim: int, act_dim: int, absorbing: int = 0) -> tuple[Windows, Ragged]:
    """(windows, transitions) of the given qualities of each task.

    Windows are grouped per (task, quality), group index task * Q + q, so that a context can be
    drawn from one quality alone, as at meta-test time where all warm-start data of a task is of
    one quality. Transitions (the targets z must explain) are pooled per task; each terminated
    episode adds `absorbing` absorbing rows to them (windows.absorbing_transitions), as many as
    a plan window can run past its end (H - 1).
    """
    wins, trs = [], []
    for group in datasets_per_task:
        for ds in group:
            rows, starts = context_window_index(ds.episodes, h)
            wins.append((normalize_transitions(rows, norms, obs_dim, act_dim), starts))
        eps = [e for ds in group for e in ds.episodes]
        pooled = [transitions(e) for e in eps] + [absorbing_transitions(e, absorbing) for e in eps]
        trs.append(normalize_transitions(np.concatenate(pooled), norms, obs_dim, act_dim))
    return Windows.from_index_list(wins, h), Ragged.from_list(trs)


def plan_arrays(datasets: list[TaskDataset], norms, horizon: int, obs_dim: int) -> Windows:
    """Each task's plan windows (normalised [s_t, a_t] rows), cut when sampled."""
    groups = []
    for ds in datasets:
        rows, starts = plan_window_index(ds.episodes, horizon)
        groups.append((normalize_plans(rows, norms, obs_dim), starts))
    return Windows.from_index_list(groups, horizon)
