"""The bank of training contexts the planner is conditioned on (eq. 5's E_phi(tau)).

Each training task gets `size` contexts, each encoded from a random set of `n_windows` of its
context windows, drawn from each data quality alone in turn (as a test task's warm-start data will
be: expert, medium or random, never mixed), so the planner sees the spread of z it meets at test time.
"""

from __future__ import annotations

import torch

from metadiffuser.context.models import ContextModel
from metadiffuser.context.pretrain import encode_task_windows
from metadiffuser.data.prepare import Windows


def learned_z_bank(context: ContextModel, windows: Windows, n_tasks: int, n_qualities: int, size: int, n_windows: int, generator: torch.Generator) -> torch.Tensor:
    """[n_tasks, size, z_dim]; `windows` holds one group per (task, quality), task-major."""
    per_q = -(-size // n_qualities)
    bank = []
    for i in range(n_tasks):
        zs = [encode_task_windows(context, windows.group(i * n_qualities + q), n_windows, generator, n_sets=per_q).cpu() for q in range(n_qualities)]
        bank.append(torch.cat(zs)[:size])
    return torch.stack(bank)


def fixed_z_bank(z: torch.Tensor, size: int) -> torch.Tensor:
    """[n_tasks, size, z_dim]: one given context per task (Ours+GT), repeated."""
    return z[:, None].expand(-1, size, -1).contiguous()
