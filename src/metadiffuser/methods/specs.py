"""What a registry entry says about a method: how to build, train and load it.

Three kinds, each chosen by one config field:

    agent      (`agent`)               the thing meta-test evaluates; its training stages and loader
    generator  (`diffusion.generator`) the plan generator of the planner agent (diffusion, CVAE)
    encoder    (`context.encoder`)     where the planner's task context z comes from
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import torch
from torch import nn

from metadiffuser.config import Config
from metadiffuser.context.pretrain import JOINT, Objective
from metadiffuser.evaluation.agent import Agent
from metadiffuser.runs import RunDir
from metadiffuser.runtime import Log


class Stage(Protocol):
    """A training stage of one seed (CLI `pretrain` / `train`): skips when its checkpoint already
    matches the config, resumes a stopped run, replaces a finished one only with `force`."""

    def __call__(self, cfg: Config, run: RunDir, /, seed: int, force: bool = False, log: Log = print, progress: bool = True) -> None: ...


class Loader(Protocol):
    """The trained agent of one seed, ready for meta-test."""

    def __call__(self, cfg: Config, run: RunDir, seed: int, device: torch.device) -> Agent: ...


@dataclass(frozen=True)
class EncoderSpec:
    name: str
    build: Callable[[int, int, int, int], nn.Module]  # (row_dim, h, z_dim, hidden) -> E: windows -> z
    objective: Objective = JOINT  # how E learns (context/pretrain.py: JOINT, CONTRASTIVE, METRIC)
    ground_truth: bool = False  # z is the task's true parameters; E is not used


@dataclass(frozen=True)
class GeneratorSpec:
    name: str
    # (DiffusionConfig, plan windows, z bank, obs_dim, act_dim, TrainRuntime) -> the trained (EMA) module
    train: Callable[..., nn.Module]
    # (cfg, checkpoint tensors, checkpoint meta, context model, normalisers, device) -> a planner
    planner: Callable[..., Any]
    # the method's name in results, from the config (e.g. beta = 1: "udiffuser")
    method: Callable[[Config], str]


@dataclass(frozen=True)
class AgentSpec:
    name: str
    sections: tuple[str, ...]  # config sections the evaluated checkpoint depends on
    stages: tuple[tuple[str, Stage], ...]  # (CLI stage name, stage function) in training order
    load: Loader
    method: Callable[[Config], str]  # the method's name in results
    keeps_snapshots: bool = False  # its training keeps snapshots (`--snapshot-every`) that `--eval.snapshot` evaluates

    def stage(self, name: str) -> Stage | None:
        """The function of CLI stage `name` (pretrain / train), or None if the agent has none."""
        return dict(self.stages).get(name)
