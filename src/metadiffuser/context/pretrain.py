"""Joint training of E, R and P on training-task transitions (paper eq. 1)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from metadiffuser.config import ContextConfig
from metadiffuser.context.corro import CorroEncoder, PooledCVAE, RelabelModel, corro_losses
from metadiffuser.context.focal import FocalEncoder, distance_metric_loss
from metadiffuser.context.models import ContextModel
from metadiffuser.data.prepare import Ragged
from metadiffuser.resume import TrainRuntime


def split_transitions(tr: torch.Tensor, obs_dim: int, act_dim: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    o, a = obs_dim, act_dim
    return tr[..., :o], tr[..., o : o + a], tr[..., o + a], tr[..., o + a + 1 :]


def pretrain_context(
    cfg: ContextConfig,
    windows: Ragged,
    trans: Ragged,
    obs_dim: int,
    act_dim: int,
    rt: TrainRuntime,
    fixed_z: torch.Tensor | None = None,
    encoder: Callable[[int, int, int, int], nn.Module] | None = None,
    objective: str = "joint",
) -> ContextModel:
    """Trains E, R, P; with `rt.state_path`, checkpoints every `rt.save_every` steps and resumes
    from there (bit-identical on CPU). With `fixed_z` [n_tasks, z_dim] (Ours+GT) the contexts are
    given and only R and P learn. `encoder` builds E (see ContextModel). `objective` says how E
    learns: "joint" with R and P (eq. 1); "contrastive" by CORRO's InfoNCE alone, "metric" by
    FOCAL's distance metric learning alone, R and P then learning on its (detached) z."""
    if objective not in ("joint", "contrastive", "metric"):
        raise ValueError(f"unknown context objective {objective!r}; choose joint, contrastive or metric")
    contrastive = objective == "contrastive"
    if contrastive and cfg.hidden_obs:
        raise ValueError("context.hidden_obs is not supported with CORRO's contrastive encoder (it embeds raw transitions)")
    generator, device = rt.generator, rt.device
    model = ContextModel.from_config(cfg, obs_dim, act_dim, encoder).to(device)
    modules: dict = {"model": model}
    corro: CorroEncoder | None = None  # the encoder, when it learns contrastively
    if contrastive:
        if not isinstance(model.encoder, CorroEncoder):
            raise ValueError(f"contrastive pretraining needs a CorroEncoder (per-transition embeddings), got {type(model.encoder).__name__}")
        corro = model.encoder
        if 2 * cfg.corro_set_size > cfg.targets_per_task:
            need = 2 * cfg.corro_set_size
            raise ValueError(f"context.corro_set_size {cfg.corro_set_size} needs context.targets_per_task >= {need} (anchor and positive sets), got {cfg.targets_per_task}")
        relabel = RelabelModel(obs_dim, act_dim, trans.n_tasks, cfg.model_hidden) if cfg.corro_relabel == "task-model" else PooledCVAE(obs_dim, act_dim)
        modules["relabel"] = relabel.to(device)
    if objective == "metric" and not isinstance(model.encoder, FocalEncoder):
        raise ValueError(f"metric pretraining needs a FocalEncoder (per-transition embeddings), got {type(model.encoder).__name__}")
    opt = torch.optim.Adam([p for m in modules.values() for p in m.parameters()], lr=cfg.lr)
    n_q = windows.n_tasks // trans.n_tasks  # window groups per task, one per data quality
    state = rt.state(modules, {"opt": opt})

    def step_fn(step: int) -> dict[str, torch.Tensor]:
        tasks = torch.randint(0, trans.n_tasks, (cfg.batch_tasks,), generator=generator)
        quality = torch.randint(0, n_q, (cfg.batch_tasks,), generator=generator)
        n_win = int(torch.randint(1, cfg.max_windows + 1, (1,), generator=generator))
        w = windows.sample(tasks * n_q + quality, n_win, generator).to(device)
        tr = trans.sample(tasks, cfg.targets_per_task, generator).to(device)
        s, a, r, s2 = split_transitions(tr, obs_dim, act_dim)
        if fixed_z is not None:
            losses = model.losses_from_z(fixed_z[tasks].to(device), s, a, r, s2)
        elif corro is not None:
            losses = model.losses_from_z(model.encode(w).detach(), s, a, r, s2)
            nce_settings = (cfg.corro_negatives, cfg.corro_temperature, generator, cfg.corro_anchor, cfg.corro_set_size)
            extra = corro_losses(corro, modules["relabel"], tasks.to(device), tr, trans.n_tasks, *nce_settings)
            losses = {**losses, **extra, "total": losses["total"] + extra["nce"] + extra["relabel"]}
        elif objective == "metric":
            z = model.encode(w)
            losses = model.losses_from_z(z.detach(), s, a, r, s2)
            dml = distance_metric_loss(z, tasks.to(device), cfg.focal_beta, cfg.focal_power, cfg.focal_eps)
            losses = {**losses, **dml, "total": losses["total"] + dml["dml"]}
        else:
            losses = model.losses(w, s, a, r, s2)
        opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        opt.step()
        return {f"{k}_loss": v.detach() for k, v in losses.items()}

    rt.loop("pretrain context", cfg.steps, step_fn, state, "context")
    model.eval()
    return model


@torch.no_grad()
def encode_task_windows(model: ContextModel, windows: torch.Tensor, n_windows: int, generator: torch.Generator, n_sets: int = 1) -> torch.Tensor:
    """[n_sets, z_dim]: contexts of one task from its windows [M, h, D].

    Each context aggregates `n_windows` windows drawn at random; with n_windows <= 0 or >= M
    every context uses all M windows (and the n_sets contexts are identical).
    """
    M = len(windows)
    if n_windows <= 0 or n_windows >= M:
        idx = torch.arange(M).expand(n_sets, M)
    else:
        idx = torch.randint(0, M, (n_sets, n_windows), generator=generator)
    dev = next(model.parameters()).device
    return model.encode(windows[idx].to(dev))
