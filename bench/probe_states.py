"""States to probe a trained planner at, shared by the bench scripts that compare planner settings."""

from __future__ import annotations

import numpy as np
import torch

from metadiffuser.data.storage import load_datasets


def warm_start_states(run, family, agent, per_task: int) -> tuple[np.ndarray, torch.Tensor]:
    """`per_task` states drawn from each test task's expert warm-start data, and that task's z from the
    same data (as at meta-test time): observations [T * per_task, obs_dim] and contexts [T * per_task, z]."""
    warm = load_datasets(run.data, family, family.test_tasks(), "expert")
    z_task = agent.contexts(warm, torch.Generator().manual_seed(0))
    rng = np.random.default_rng(0)
    obs, zs = [], []
    for j, ds in enumerate(warm):
        states = np.concatenate([e.observations[:-1] for e in ds.episodes])
        obs.append(states[rng.integers(0, len(states), per_task)])
        zs.append(z_task[j : j + 1].expand(per_task, -1))
    return np.concatenate(obs).astype(np.float32), torch.cat(zs)
