"""Training the context-conditioned noise model (paper eq. 5) with context dropout and EMA."""

from __future__ import annotations

import copy
import math

import torch

from metadiffuser.config import DiffusionConfig
from metadiffuser.data.prepare import Windows
from metadiffuser.diffusion.process import GaussianDiffusion
from metadiffuser.nn.plan_transformer import PlanTransformer
from metadiffuser.nn.temporal_unet import TemporalUnet
from metadiffuser.resume import TrainRuntime


class EMA:
    """Exponential moving average of a model's weights (the weights used for planning)."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = decay
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        for e, p in zip(self.model.parameters(), model.parameters()):
            e.mul_(self.decay).add_(p.detach(), alpha=1 - self.decay)
        for eb, b in zip(self.model.buffers(), model.buffers()):
            eb.copy_(b)

    @torch.no_grad()
    def copy_from(self, model: torch.nn.Module) -> None:
        self.model.load_state_dict(model.state_dict())


def first_state_mask(horizon: int, obs_dim: int, act_dim: int) -> torch.Tensor:
    """[H, D] mask pinning s_0, the state the plan starts from."""
    m = torch.zeros(horizon, obs_dim + act_dim)
    m[0, :obs_dim] = 1
    return m


def loss_weights(horizon: int, obs_dim: int, act_dim: int, action_weight: float) -> torch.Tensor:
    """[H, D] weights: 1 everywhere, `action_weight` on a_0 (the executed action)."""
    w = torch.ones(horizon, obs_dim + act_dim)
    w[0, obs_dim:] = action_weight
    return w


def learning_rate(cfg: DiffusionConfig, step: int) -> float:
    """The learning rate of training step `step` (0-based): `cfg.lr` throughout, or with the cosine
    schedule a linear warm-up to it over `warmup_steps`, then a cosine decay to `lr_final` x lr at the
    last step. A function of the step alone, so a resumed run follows the same schedule."""
    if cfg.lr_schedule == "constant":
        return cfg.lr
    if cfg.lr_schedule != "cosine":
        raise ValueError(f"unknown learning-rate schedule {cfg.lr_schedule!r}; choose 'constant' or 'cosine'")
    if cfg.warmup_steps < 0 or not 0.0 <= cfg.lr_final <= 1.0:
        raise ValueError(f"cosine schedule needs warmup_steps >= 0 and 0 <= lr_final <= 1, got {cfg.warmup_steps}, {cfg.lr_final}")
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    span = max(cfg.steps - 1 - cfg.warmup_steps, 1)
    progress = min((step - cfg.warmup_steps) / span, 1.0)
    return cfg.lr * (cfg.lr_final + (1 - cfg.lr_final) * 0.5 * (1 + math.cos(math.pi * progress)))


def apply_learning_rate(opt: torch.optim.Optimizer, cfg: DiffusionConfig, step: int) -> dict[str, torch.Tensor]:
    """Sets `opt`'s rate for training step `step` by `learning_rate`; returns it as a metric to log
    (nothing for the constant schedule, whose logs and runs stay as they were). Shared by every plan
    generator trained on a DiffusionConfig, so the CVAE-Planner gets the diffusion model's schedule."""
    if cfg.lr_schedule == "constant":
        return {}
    lr = learning_rate(cfg, step)
    for group in opt.param_groups:
        group["lr"] = lr
    return {"lr": torch.tensor(lr)}


def build_noise_model(cfg: DiffusionConfig, obs_dim: int, act_dim: int, z_dim: int) -> TemporalUnet | PlanTransformer:
    """The noise model `cfg.network` names, at the plan's horizon and transition size."""
    if cfg.network == "transformer":
        return PlanTransformer(cfg.horizon, obs_dim + act_dim, z_dim, width=cfg.tf_width, depth=cfg.tf_depth, heads=cfg.tf_heads)
    return TemporalUnet(cfg.horizon, obs_dim + act_dim, z_dim, dim=cfg.dim, dim_mults=tuple(cfg.dim_mults))


def train_diffusion(
    cfg: DiffusionConfig,
    plans: Windows,
    z_bank: torch.Tensor,
    obs_dim: int,
    act_dim: int,
    rt: TrainRuntime,
) -> tuple[torch.nn.Module, GaussianDiffusion]:
    """Returns the EMA noise model. z_bank[n_tasks, n_bank, z_dim] holds contexts per train task.
    With `rt.state_path`, checkpoints every `rt.save_every` steps and resumes from there."""
    generator, device = rt.generator, rt.device
    if not 0.0 <= cfg.beta <= 1.0:
        raise ValueError(f"context dropout beta must be in [0, 1], got {cfg.beta}")
    n_tasks, n_bank, z_dim = z_bank.shape
    if n_tasks != plans.n_tasks:
        raise ValueError(f"z bank has {n_tasks} tasks but the plan data has {plans.n_tasks}")
    model = build_noise_model(cfg, obs_dim, act_dim, z_dim).to(device)
    diffusion = GaussianDiffusion(cfg.n_steps, cfg.schedule, cfg.predict_epsilon)
    ema = EMA(model, cfg.ema_decay)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    mask = first_state_mask(cfg.horizon, obs_dim, act_dim).to(device)
    weights = loss_weights(cfg.horizon, obs_dim, act_dim, cfg.action_weight).to(device)
    k_weights = None if cfg.loss_weighting == "uniform" else diffusion.step_weights(cfg.loss_weighting, cfg.snr_gamma).to(device)
    learning_rate(cfg, 0)  # a bad schedule fails before training starts
    z_bank = z_bank.to(device)
    state = rt.state({"model": model, "ema": ema.model}, {"opt": opt})

    def step_fn(step: int) -> dict[str, torch.Tensor]:
        tasks = torch.randint(0, n_tasks, (cfg.batch_size,), generator=generator)
        x0 = plans.sample(tasks, 1, generator)[:, 0].to(device)
        z = z_bank[tasks.to(device), torch.randint(0, n_bank, (cfg.batch_size,), generator=generator).to(device)]
        keep = (torch.rand(cfg.batch_size, generator=generator) >= cfg.beta).float().to(device)
        loss = diffusion.loss(model, x0, z, keep, mask, weights, generator=None, step_weights=k_weights)
        lr = apply_learning_rate(opt, cfg, step)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step % cfg.ema_every == 0:
            if step < cfg.ema_start:
                ema.copy_from(model)
            else:
                ema.update(model)
        return {"loss": loss.detach(), **lr}

    rt.loop("train diffusion", cfg.steps, step_fn, state, "diffusion")
    return ema.model, diffusion
