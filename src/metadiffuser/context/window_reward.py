"""The appendix-H reward model: the first (down-sampling) half of the temporal U-Net over a plan
window, with the context embedding added in every residual block, and a final linear layer to
a scalar, the window's return J(x, z).

The library's default R is a per-transition MLP (J = sum_t R(s_t, a_t, z)); `--context.reward-arch
unet` uses this model instead (bench/planner/reward_arch.py measures the two on held-out tasks).
"""

from __future__ import annotations

from typing import cast

import torch
from torch import nn

from metadiffuser.data.episodes import TaskDataset
from metadiffuser.data.normalizer import TrajectoryNormalizers
from metadiffuser.data.prepare import Windows, normalize_transitions
from metadiffuser.data.windows import context_window_index
from metadiffuser.nn.temporal_unet import ResidualTemporalBlock
from metadiffuser.resume import TrainRuntime


class WindowReturnModel(nn.Module):
    def __init__(self, horizon: int, transition_dim: int, z_dim: int, dim: int = 32, dim_mults: tuple[int, ...] = (1, 2), embed_dim: int = 64):
        super().__init__()
        if horizon % (2 ** (len(dim_mults) - 1)):
            raise ValueError(f"horizon {horizon} must be divisible by 2^(levels-1) for dim_mults={dim_mults}")
        self.horizon, self.transition_dim = horizon, transition_dim
        self.context_mlp = nn.Sequential(nn.Linear(z_dim, 256), nn.Mish(), nn.Linear(256, embed_dim))
        dims = [transition_dim] + [dim * m for m in dim_mults]
        self.blocks = nn.ModuleList()
        length = horizon
        for i, (cin, cout) in enumerate(zip(dims[:-1], dims[1:])):
            last = i == len(dim_mults) - 1
            self.blocks.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(cin, cout, embed_dim),
                        ResidualTemporalBlock(cout, cout, embed_dim),
                        nn.Conv1d(cout, cout, 3, stride=2, padding=1) if not last else nn.Identity(),
                    ]
                )
            )
            length = length if last else length // 2
        self.out = nn.Linear(dims[-1] * length, 1)

    def forward(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """x[B, H, D] normalised plan, z[B, z_dim] -> J[B] (sum of normalised rewards)."""
        emb = self.context_mlp(z)
        h = x.transpose(1, 2)
        for res1, res2, down in cast("list[tuple[nn.Module, nn.Module, nn.Module]]", self.blocks):
            h = down(res2(res1(h, emb), emb))
        return self.out(h.flatten(1)).squeeze(-1)


def return_windows(datasets_per_task: list[list[TaskDataset]], norms: TrajectoryNormalizers, horizon: int, obs_dim: int, act_dim: int) -> Windows:
    """Per task: its H-step windows [M, H, obs_dim + act_dim + 1], normalised (s_t, a_t) rows with
    the row's normalised reward last; a window's return is the sum of that column."""
    out = []
    for group in datasets_per_task:
        rows, starts = context_window_index([e for ds in group for e in ds.episodes], horizon)
        out.append((normalize_transitions(rows, norms, obs_dim, act_dim)[:, : obs_dim + act_dim + 1], starts))
    return Windows.from_index_list(out, horizon)


def train_window_return(model: WindowReturnModel, windows: Windows, z_bank: torch.Tensor, steps: int, lr: float, batch_size: int, rt: TrainRuntime) -> WindowReturnModel:
    """Least squares on window returns; each window's z is a random entry of its task's bank row
    (as the plan generator sees them). Resumable like every stage."""
    if z_bank.shape[0] != windows.n_tasks:
        raise ValueError(f"z bank has {z_bank.shape[0]} tasks but the return windows have {windows.n_tasks}")
    generator, device = rt.generator, rt.device
    model = model.to(device).train()
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    state = rt.state({"window_reward": model}, {"opt": opt})

    def step_fn(step: int) -> dict[str, torch.Tensor]:
        tasks = torch.randint(0, windows.n_tasks, (batch_size,), generator=generator)
        w = windows.sample(tasks, 1, generator)[:, 0].to(device)
        z = z_bank[tasks, torch.randint(0, z_bank.shape[1], (batch_size,), generator=generator)].to(device)
        loss = (model(w[..., :-1], z) - w[..., -1].sum(-1)).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return {"return_loss": loss.detach()}

    rt.loop("train window return", steps, step_fn, state, "window_reward")
    return model.eval()
