"""The planner as an Agent (evaluation.agent): it infers each test task's z, then re-plans every step."""

from __future__ import annotations

from collections.abc import Callable

import torch

from metadiffuser.data.episodes import TaskDataset
from metadiffuser.planning.planner import Planner, ReplanningPolicy

# (warm-start datasets of the test tasks, generator) -> their contexts [n_tasks, z_dim]
ContextSource = Callable[[list[TaskDataset], torch.Generator], torch.Tensor]


class PlannerAgent:
    """A Planner (MetaDiffuser, its ablations, CVAE-Planner) and where its contexts come from:
    inferred from warm-start data by the learned encoder, or the tasks' true parameters (Ours+GT)."""

    def __init__(self, planner: Planner, contexts: ContextSource):
        self.planner, self._contexts = planner, contexts

    def contexts(self, warm: list[TaskDataset], generator: torch.Generator) -> torch.Tensor:
        return self._contexts(warm, generator)

    def policy(self, warm: list[TaskDataset], episodes_per_task: int, generator: torch.Generator) -> ReplanningPolicy:
        z = self.contexts(warm, generator)
        return ReplanningPolicy(self.planner, z.repeat_interleave(episodes_per_task, dim=0), generator)

    def with_planner(self, planner: Planner) -> PlannerAgent:
        """The same contexts for another planner (e.g. the same models with other solver settings)."""
        return PlannerAgent(planner, self._contexts)
