"""Ours+GT (paper Table 3): the task's ground-truth parameters in place of the learned context.

z = the family's parameter features (Point-Robot: the goal; MuJoCo: what the expert sees),
zero-padded to z_dim, so the planner and the R / P models keep their shapes.
"""

from __future__ import annotations

import numpy as np
import torch

from metadiffuser.envs.base import Task, TaskFamily


def gt_contexts(family: TaskFamily, tasks: list[Task], z_dim: int) -> torch.Tensor:
    feats = np.stack([np.asarray(family.context_features(t.params), dtype=np.float32).reshape(-1) for t in tasks])
    if feats.shape[1] > z_dim:
        raise ValueError(f"{family.name} has {feats.shape[1]} task features, more than z_dim={z_dim}")
    z = np.zeros((len(tasks), z_dim), dtype=np.float32)
    z[:, : feats.shape[1]] = feats
    return torch.from_numpy(z)
