"""Batched meta-test episodes: every episode of every test task advances with one policy call."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from tqdm.auto import tqdm

from metadiffuser.context.models import ContextModel
from metadiffuser.context.pretrain import encode_task_windows
from metadiffuser.data.episodes import TaskDataset
from metadiffuser.data.normalizer import TrajectoryNormalizers
from metadiffuser.data.prepare import normalize_transitions
from metadiffuser.data.windows import context_windows
from metadiffuser.envs.base import Task, TaskFamily

# (observations of the active envs [n, obs_dim], their env indices [n]) -> actions [n, act_dim]
BatchPolicy = Callable[[np.ndarray, np.ndarray], np.ndarray]


@runtime_checkable
class RewardObserver(Protocol):
    """A batch policy that is told each step's rewards (Prompt-DT's return-to-go needs them)."""

    def observe(self, rewards: np.ndarray, env_indices: np.ndarray) -> None:
        """The rewards [n] of the last step of the active envs `env_indices` [n]."""


def run_episodes(
    family: TaskFamily,
    tasks: list[Task],
    policy: BatchPolicy,
    episodes_per_task: int,
    seed: int,
    desc: str | None = None,
    success: np.ndarray | None = None,
) -> np.ndarray:
    """Returns [n_tasks, episodes_per_task]. Env j = (task j // E, episode j % E), reset with seed + j.
    A policy with an `observe(rewards, env_indices)` method is told each step's rewards (Prompt-DT
    needs them for its return-to-go). `success` [n_tasks, E], if given, is filled with whether each
    episode reached the env's `info["success"]` (Meta-World) at any step."""
    observe = policy.observe if isinstance(policy, RewardObserver) else None
    E = episodes_per_task
    envs = [family.make_env(tasks[j // E]) for j in range(len(tasks) * E)]
    obs = np.stack([env.reset(seed=seed + j)[0] for j, env in enumerate(envs)]).astype(np.float32)
    returns = np.zeros(len(envs))
    reached = np.zeros(len(envs), dtype=bool)
    active = np.arange(len(envs))
    bar = tqdm(total=family.episode_length, desc=desc, disable=desc is None, leave=False, mininterval=1.0)
    while len(active):
        actions = policy(obs[active], active)
        still, rewards = [], np.zeros(len(active))
        for k, (a, j) in enumerate(zip(actions, active)):
            o, r, term, trunc, info = envs[j].step(a)
            obs[j] = o
            returns[j] += r
            rewards[k] = r
            reached[j] |= bool(info.get("success", False))
            if not (term or trunc):
                still.append(j)
        if observe is not None:
            observe(rewards, active)
        active = np.asarray(still, dtype=int)
        bar.update(1)
    bar.close()
    for env in envs:
        env.close()
    if success is not None:
        success[...] = reached.reshape(len(tasks), E)
    return returns.reshape(len(tasks), E)


class TimedPolicy:
    """A BatchPolicy that measures its own wall time per call (one call = one env step of
    every active episode)."""

    def __init__(self, policy: BatchPolicy):
        self.policy, self.calls, self.seconds = policy, 0, 0.0
        if isinstance(policy, RewardObserver):
            self.observe = policy.observe

    def __call__(self, obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        a = self.policy(obs, idx)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        return a

    @property
    def ms_per_call(self) -> float:
        return 1000 * self.seconds / max(self.calls, 1)


def oracle_policy(family: TaskFamily, tasks: list[Task], episodes_per_task: int) -> BatchPolicy:
    params = np.stack([tasks[j // episodes_per_task].params for j in range(len(tasks) * episodes_per_task)])

    def act(obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        return family.expert_action(obs, params[idx])

    return act


def infer_contexts(
    model: ContextModel,
    warm: list[TaskDataset],
    norms: TrajectoryNormalizers,
    n_windows: int,
    obs_dim: int,
    act_dim: int,
    generator: torch.Generator,
) -> torch.Tensor:
    """[n_tasks, z_dim]: each test task's z from its warm-start data (no weight is updated)."""
    zs = []
    for ds in warm:
        w = torch.from_numpy(normalize_transitions(context_windows(ds.episodes, model.h), norms, obs_dim, act_dim))
        zs.append(encode_task_windows(model, w, n_windows, generator, n_sets=1)[0])
    return torch.stack(zs)
