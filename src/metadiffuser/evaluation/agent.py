"""What meta-test evaluates: an Agent turns the test tasks' warm-start data into a batch policy.

    Agent.policy(warm, episodes_per_task, generator) -> BatchPolicy

`warm[j]` is test task j's warm-start dataset (a context to infer, or a prompt to take); env
i of the policy's batch is episode i % E of task i // E. A policy that also implements
RewardObserver is told each step's rewards (Prompt-DT's return-to-go needs them). The planner
(MetaDiffuser, its ablations, CVAE-Planner) and Prompt-DT implement it; `meta_test` needs nothing else.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch

from metadiffuser.data.episodes import TaskDataset
from metadiffuser.envs.base import TaskFamily
from metadiffuser.evaluation.rollout import BatchPolicy, RewardObserver, TimedPolicy, run_episodes

__all__ = ["Agent", "RewardObserver", "meta_test"]


class Agent(Protocol):
    def policy(self, warm: list[TaskDataset], episodes_per_task: int, generator: torch.Generator) -> BatchPolicy:
        """A batch policy for len(warm) x episodes_per_task envs, adapted to each task's warm-start data."""
        ...


def meta_test(
    family: TaskFamily,
    agent: Agent,
    warm: list[TaskDataset],
    episodes_per_task: int,
    seed: int,
    generator: torch.Generator,
    desc: str | None = None,
    success: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Returns [n_test, E] of `agent` on the family's test tasks given their `warm` datasets, and
    its milliseconds per env step (all episodes in one batch)."""
    policy = TimedPolicy(agent.policy(warm, episodes_per_task, generator))
    rets = run_episodes(family, family.test_tasks(), policy, episodes_per_task, seed=1000 * seed, desc=desc, success=success)
    return rets, policy.ms_per_call
