"""Joint training of E, R and P on training-task transitions (paper eq. 1)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from metadiffuser.config import ContextConfig
from metadiffuser.context.corro import CorroEncoder, PooledCVAE, RelabelModel, corro_losses
from metadiffuser.context.focal import FocalEncoder, distance_metric_loss
from metadiffuser.context.models import ContextModel
from metadiffuser.data.prepare import Ragged, Windows
from metadiffuser.resume import TrainRuntime


def split_transitions(tr: torch.Tensor, obs_dim: int, act_dim: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    o, a = obs_dim, act_dim
    return tr[..., :o], tr[..., o : o + a], tr[..., o + a], tr[..., o + a + 1 :]


@dataclass(frozen=True)
class Batch:
    """One pretraining batch: windows `w` [B, N, h, D] of each drawn task, its target transitions split
    into (s, a, r, s'), and the modules that learn on it."""

    cfg: ContextConfig
    model: ContextModel
    modules: dict[str, nn.Module]
    tasks: torch.Tensor
    n_tasks: int
    w: torch.Tensor
    tr: torch.Tensor
    s: torch.Tensor
    a: torch.Tensor
    r: torch.Tensor
    s2: torch.Tensor
    generator: torch.Generator


def _joint(b: Batch) -> dict[str, torch.Tensor]:
    return b.model.losses(b.w, b.s, b.a, b.r, b.s2)


def _contrastive(b: Batch) -> dict[str, torch.Tensor]:
    c = b.cfg
    losses = b.model.losses_from_z(b.model.encode(b.w).detach(), b.s, b.a, b.r, b.s2)
    nce_settings = (c.corro_negatives, c.corro_temperature, b.generator, c.corro_anchor, c.corro_set_size, c.corro_negatives_of)
    encoder, relabel = b.model.encoder, b.modules["relabel"]
    assert isinstance(encoder, CorroEncoder) and isinstance(relabel, RelabelModel | PooledCVAE)  # pretrain_context checked both
    extra = corro_losses(encoder, relabel, b.tasks.to(b.w.device), b.tr, b.n_tasks, *nce_settings, hidden_columns=b.model.hidden_columns)
    return {**losses, **extra, "total": losses["total"] + extra["nce"] + extra["relabel"]}


def _metric(b: Batch) -> dict[str, torch.Tensor]:
    c = b.cfg
    z = b.model.encode(b.w)
    losses = b.model.losses_from_z(z.detach(), b.s, b.a, b.r, b.s2)
    dml = distance_metric_loss(z, b.tasks.to(b.w.device), c.focal_beta, c.focal_power, c.focal_eps)
    return {**losses, **dml, "total": losses["total"] + dml["dml"]}


def _corro_modules(cfg: ContextConfig, obs_dim: int, act_dim: int, n_tasks: int) -> dict[str, nn.Module]:
    """CORRO's negative generator, learning beside the encoder."""
    if 2 * cfg.corro_set_size > cfg.targets_per_task:
        need = 2 * cfg.corro_set_size
        raise ValueError(f"context.corro_set_size {cfg.corro_set_size} needs context.targets_per_task >= {need} (anchor and positive sets), got {cfg.targets_per_task}")
    if cfg.corro_anchor == "pooled" and cfg.corro_relabel == "cvae":
        raise ValueError(
            "context.corro_relabel cvae samples (r, s') of no task, so it cannot relabel pooled anchors under theirs: add --context.corro-anchor real (CORRO's own pairing)"
        )
    relabel = RelabelModel(obs_dim, act_dim, n_tasks, cfg.model_hidden) if cfg.corro_relabel == "task-model" else PooledCVAE(obs_dim, act_dim)
    return {"relabel": relabel}


@dataclass(frozen=True)
class Objective:
    """How E learns (an EncoderSpec names one): `losses` of a batch (R's and P's with its own),
    `encoder` the encoder class it needs (None: any), `modules` what else it trains beside E, R, P."""

    name: str
    losses: Callable[[Batch], dict[str, torch.Tensor]]
    encoder: type[nn.Module] | None = None
    modules: Callable[[ContextConfig, int, int, int], dict[str, nn.Module]] | None = None


JOINT = Objective("joint", _joint)  # with R and P (eq. 1)
# CORRO's InfoNCE over per-transition embeddings, against relabelled negatives; R and P on its detached z
CONTRASTIVE = Objective("contrastive", _contrastive, CorroEncoder, _corro_modules)
METRIC = Objective("metric", _metric, FocalEncoder)  # FOCAL's distance metric learning; R and P on its detached z


def pretrain_context(
    cfg: ContextConfig,
    windows: Windows,
    trans: Ragged,
    obs_dim: int,
    act_dim: int,
    rt: TrainRuntime,
    fixed_z: torch.Tensor | None = None,
    encoder: Callable[[int, int, int, int], nn.Module] | None = None,
    objective: Objective = JOINT,
) -> ContextModel:
    """Trains E, R, P; with `rt.state_path`, checkpoints every `rt.save_every` steps and resumes
    from there (bit-identical on CPU). With `fixed_z` [n_tasks, z_dim] (Ours+GT) the contexts are
    given and only R and P learn. `encoder` builds E (see ContextModel); `objective` says how it learns."""
    generator, device = rt.generator, rt.device
    model = ContextModel.from_config(cfg, obs_dim, act_dim, encoder).to(device)
    if objective.encoder is not None and not isinstance(model.encoder, objective.encoder):
        need = objective.encoder.__name__
        raise ValueError(f"{objective.name} pretraining needs a {need} (per-transition embeddings), got {type(model.encoder).__name__}")
    extra = objective.modules(cfg, obs_dim, act_dim, trans.n_tasks) if objective.modules else {}
    modules: dict[str, nn.Module] = {"model": model, **{k: m.to(device) for k, m in extra.items()}}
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
        else:
            losses = objective.losses(Batch(cfg, model, modules, tasks, trans.n_tasks, w, tr, s, a, r, s2, generator))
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
