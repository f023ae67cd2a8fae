"""The task-family abstraction shared by every benchmark.

A *family* is a distribution over MDPs (tasks) that share state and action spaces. Each
family fixes 40 tasks from a task seed and splits them into disjoint train and test sets,
so that every stage of the pipeline sees the same tasks.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np


@dataclass(frozen=True)
class Task:
    """One MDP of a family.

    `params` is the ground-truth task parameter vector (e.g. the goal of Point-Robot). It is
    what an oracle or a ground-truth context encoder may see; the learned method never does.
    """

    family: str
    index: int
    params: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        p = np.asarray(self.params, dtype=np.float64).reshape(-1)
        p.setflags(write=False)
        object.__setattr__(self, "params", p)

    def to_json(self) -> dict:
        return {"family": self.family, "index": self.index, "params": self.params.tolist()}

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Task)
            and self.family == other.family
            and self.index == other.index
            and np.array_equal(self.params, other.params)
        )

    def __hash__(self) -> int:
        return hash((self.family, self.index, self.params.tobytes()))


class TaskFamily(abc.ABC):
    """A multi-task benchmark: tasks, their split, and an env factory."""

    name: str
    obs_dim: int
    act_dim: int
    episode_length: int
    n_tasks: int = 40
    n_test: int = 10
    task_seed: int = 0
    # Analytic-expert families calibrate their medium mixture on this many train tasks (None: all
    # of them); it shapes the data, so describe() records it and a change re-collects.
    calibration_tasks: int | None = None
    # Which published definition a family follows where several exist (e.g. "corro" / "pearl" for
    # Ant-Dir); describe() records it, so data collected on one variant are never reused for another.
    variant: str | None = None
    # Capabilities, declared (not probed): the expert is a shipped learned policy (MuJoCo; else
    # analytic or scripted), and episodes report info["success"] (Meta-World).
    learned_experts: bool = False
    reports_success: bool = False
    # Observation dimensions that change from task to task but that no task's reward or dynamics
    # depend on (Meta-World reach's resting puck). Left visible, E names training tasks by them and
    # places a test task by the wrong neighbour; every preset hides them from E (context.hidden_obs).
    task_irrelevant_obs: tuple[int, ...] = ()
    # Transitions per anchor / positive / negative for CORRO's InfoNCE (their embeddings averaged).
    # Where tasks differ in dynamics alone, one transition carries a few percent of task signal:
    # CORRO's encoder trained on single ones barely tells Hopper-Param's tasks apart, on sets of 8
    # it names every task (docs/results/hopper-param.md). Every preset takes the family's value.
    corro_set_size: int = 1
    # Which suite the family belongs to, declared by each: what presets are tuned for (episode length,
    # expert kind, data sizes). A new family picks the suite whose settings suit it.
    suite: Literal["toy", "mujoco", "metaworld"]

    @abc.abstractmethod
    def _sample_params(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw `n` task parameter vectors, shape [n, P]."""

    @abc.abstractmethod
    def make_env(self, task: Task) -> gym.Env:
        """A fresh Gymnasium env for `task` (its own copy of any simulator state)."""

    def sample_tasks(self, n: int, seed: int) -> list[Task]:
        """`n` tasks drawn with `seed`; the same seed always gives the same tasks."""
        if n <= 0:
            raise ValueError(f"sample_tasks needs n >= 1, got {n}")
        params = self._sample_params(n, np.random.default_rng(seed))
        return [Task(self.name, i, p) for i, p in enumerate(params)]

    def all_tasks(self) -> list[Task]:
        return self.sample_tasks(self.n_tasks, self.task_seed)

    def _split(self) -> tuple[list[Task], list[Task]]:
        tasks = self.all_tasks()
        order = np.random.default_rng(self.task_seed + 1).permutation(len(tasks))
        test = sorted((tasks[i] for i in order[: self.n_test]), key=lambda t: t.index)
        train = sorted((tasks[i] for i in order[self.n_test :]), key=lambda t: t.index)
        return train, test

    def train_tasks(self) -> list[Task]:
        return self._split()[0]

    def test_tasks(self) -> list[Task]:
        return self._split()[1]

    def use_experts_from(self, folder: Path) -> None:
        """Take the expert and medium policies from `folder` instead of the shipped ones."""
        raise ValueError(f"{self.name} has an analytic or scripted expert; data.experts_dir applies to the MuJoCo families")

    def use_train_tasks(self, n: int) -> None:
        """Train on `n` tasks instead of the family's own number (families with a fixed task pool)."""
        raise ValueError(
            f"{self.name} draws its train and test tasks from one seeded pool; data.train_tasks applies to the Meta-World families"
        )

    def expert_action(self, obs: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The Oracle's action for observations [..., obs_dim] of the task with `params`."""
        raise NotImplementedError(f"{self.name} has no expert")

    def noisy_expert_action(self, obs: np.ndarray, params: np.ndarray, noise: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The expert's action (`action`, already computed) with exploration noise (normalised
        action units), in the box. By default the noise is added to the action; a family whose
        expert saturates (an analytic controller clipped to the box) adds it before the clip,
        where it does not pull saturated actions inward."""
        return np.clip(action + noise, -1.0, 1.0)

    def medium_action(self, obs: np.ndarray, params: np.ndarray) -> np.ndarray:
        """A learned medium policy's action (families with `learned_experts` only)."""
        raise NotImplementedError(f"{self.name} has no learned medium policy")

    def expert_info(self) -> dict:
        """Metadata of the family's learned experts (none for analytic or scripted experts)."""
        return {}

    def snapshot_state(self, env: gym.Env):
        """The simulator state of `env` (to replay a plan open-loop from it later)."""
        raise NotImplementedError(f"{self.name} cannot snapshot its simulator state")

    def restore_state(self, env: gym.Env, snapshot) -> np.ndarray:
        """Put `env` (freshly reset) into `snapshot`; returns the observation there."""
        raise NotImplementedError(f"{self.name} cannot restore a simulator state")

    def context_features(self, params: np.ndarray) -> np.ndarray:
        """The ground-truth context of a task (Ours+GT), roughly unit scale."""
        return np.asarray(params, dtype=np.float64)

    def param_summary(self, params: np.ndarray) -> float:
        """One number that orders tasks (figures colour tasks by it)."""
        return float(np.asarray(params).reshape(-1)[0])

    def describe(self) -> dict:
        return {
            "name": self.name,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "episode_length": self.episode_length,
            "n_tasks": self.n_tasks,
            "n_test": self.n_test,
            "task_seed": self.task_seed,
        } | ({"calibration_tasks": self.calibration_tasks} if self.calibration_tasks is not None else {}) | ({"variant": self.variant} if self.variant is not None else {})
