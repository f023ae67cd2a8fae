"""Loading what a run holds: its training data and its context model (the agents load through
`methods.registry.load_agent`)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from metadiffuser.checkpoint import load_module
from metadiffuser.config import Config
from metadiffuser.context.models import ContextModel
from metadiffuser.data.episodes import TaskDataset
from metadiffuser.data.normalizer import TrajectoryNormalizers
from metadiffuser.data.prepare import Ragged, Windows, context_arrays
from metadiffuser.data.storage import load_datasets
from metadiffuser.envs import Task, TaskFamily
from metadiffuser.runs import CONTEXT_SECTIONS, RunDir, family_of, load_stage_checkpoint


def train_data(cfg: Config, run: RunDir) -> tuple[TaskFamily, list[Task], dict[str, list[TaskDataset]]]:
    """The family, its training tasks, and their datasets of each quality the context model uses."""
    family = family_of(cfg)
    tasks = family.train_tasks()
    qualities = list(dict.fromkeys(("expert", *cfg.context.train_qualities)))
    by_q = {q: load_datasets(run.data, family, tasks, q) for q in qualities}
    return family, tasks, by_q


def context_data(cfg: Config, family: TaskFamily, by_q: dict, norms: TrajectoryNormalizers) -> tuple[Windows, Ragged]:
    """Context windows (grouped per task and quality) and target transitions of the train tasks."""
    n_tasks = len(by_q["expert"])
    groups = [[by_q[q][i] for q in cfg.context.train_qualities] for i in range(n_tasks)]
    return context_arrays(groups, norms, cfg.context.h, family.obs_dim, family.act_dim, absorbing=cfg.diffusion.horizon - 1)


def load_context(
    cfg: Config, run: RunDir, seed: int, device: torch.device, encoder: Callable[..., nn.Module], name: str = "context"
) -> tuple[ContextModel, TrajectoryNormalizers]:
    """The context model in seed_<s>/<name>.safetensors (a TD agent's has its own name), its encoder E
    built by `encoder` (the config's encoder entry: `methods.components.context_of` passes it), and its
    normalisers."""
    tensors, meta = load_stage_checkpoint(cfg, run.ckpt(seed, name), "context", CONTEXT_SECTIONS)
    model = ContextModel.from_config(cfg.context, meta["obs_dim"], meta["act_dim"], encoder)
    load_module(model, tensors, "model")
    return model.to(device).eval(), TrajectoryNormalizers.from_state_dict(tensors)

