"""Loading what a run holds: its training data, its context model, its evaluated agent."""

from __future__ import annotations

from pathlib import Path

import torch

from metadiffuser.checkpoint import load_module
from metadiffuser.config import Config
from metadiffuser.context.models import ContextModel
from metadiffuser.data.episodes import TaskDataset
from metadiffuser.data.normalizer import TrajectoryNormalizers
from metadiffuser.data.prepare import Ragged, context_arrays
from metadiffuser.data.storage import load_datasets
from metadiffuser.envs import Task, TaskFamily
from metadiffuser.runs import CONTEXT_SECTIONS, RunDir, family_of, load_config, load_stage_checkpoint
from metadiffuser.runtime import resolve_device


def train_data(cfg: Config, run: RunDir) -> tuple[TaskFamily, list[Task], dict[str, list[TaskDataset]]]:
    """The family, its training tasks, and their datasets of each quality the context model uses."""
    family = family_of(cfg)
    tasks = family.train_tasks()
    qualities = list(dict.fromkeys(("expert", *cfg.context.train_qualities)))
    by_q = {q: load_datasets(run.data, family, tasks, q) for q in qualities}
    return family, tasks, by_q


def context_data(cfg: Config, family: TaskFamily, by_q: dict, norms: TrajectoryNormalizers) -> tuple[Ragged, Ragged]:
    """Context windows (grouped per task and quality) and target transitions of the train tasks."""
    n_tasks = len(by_q["expert"])
    groups = [[by_q[q][i] for q in cfg.context.train_qualities] for i in range(n_tasks)]
    return context_arrays(groups, norms, cfg.context.h, family.obs_dim, family.act_dim, absorbing=cfg.diffusion.horizon - 1)


def load_context(cfg: Config, run: RunDir, seed: int, device: torch.device, name: str = "context") -> tuple[ContextModel, TrajectoryNormalizers]:
    """The context model in seed_<s>/<name>.safetensors (a TD agent's has its own name) and its normalisers."""
    from metadiffuser.methods.registry import encoder_of

    tensors, meta = load_stage_checkpoint(cfg, run.ckpt(seed, name), "context", CONTEXT_SECTIONS)
    model = ContextModel.from_config(cfg.context, meta["obs_dim"], meta["act_dim"], encoder_of(cfg).build)
    load_module(model, tensors, "model")
    return model.to(device).eval(), TrajectoryNormalizers.from_state_dict(tensors)


def load_agent(cfg: Config, run: RunDir, seed: int, device: torch.device):
    """What `evaluate` rolls out (an evaluation.agent.Agent), built by the config's agent entry."""
    from metadiffuser.methods.registry import agent_of

    return agent_of(cfg).load(cfg, run, seed, device)


def open_run(path: Path, seed: int, device: str = "cpu", context: str = "context"):
    """(run, config, family, context model, normalisers) of an existing run: what tools that
    inspect a trained run (bench/) start from; `context` names the checkpoint (a TD agent's
    encoder is `<agent>_context`)."""
    run = RunDir(path)
    cfg = load_config(run)
    from metadiffuser.methods.td_agent import context_config

    cfg = context_config(cfg, context)  # a TD agent's encoder was trained with the agent's own encoder
    model, norms = load_context(cfg, run, seed, resolve_device(device), name=context)
    return run, cfg, family_of(cfg), model, norms
