"""What a registry entry says about a method: how to build, train and load it.

Three kinds, each chosen by one config field:

    agent      (`agent`)               the thing meta-test evaluates; its training stages and loader
    generator  (`diffusion.generator`) the plan generator of the planner agent (diffusion, CVAE)
    encoder    (`context.encoder`)     where the planner's task context z comes from
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from torch import nn

# A training stage of one seed: stage(cfg, run, seed, force=..., log=..., progress=...) -> None
Stage = Callable[..., None]


@dataclass(frozen=True)
class EncoderSpec:
    name: str
    build: Callable[[int, int, int, int], nn.Module]  # (row_dim, h, z_dim, hidden) -> E: windows -> z
    # how E learns: "joint" with R and P (eq. 1); "contrastive" (CORRO's InfoNCE) or "metric" (FOCAL's
    # distance metric learning) alone, R and P then learning on its detached z
    objective: str = "joint"
    ground_truth: bool = False  # z is the task's true parameters; E is not used


@dataclass(frozen=True)
class GeneratorSpec:
    name: str
    # (DiffusionConfig, plan windows, z bank, obs_dim, act_dim, TrainRuntime) -> the trained (EMA) module
    train: Callable[..., nn.Module]
    # (cfg, checkpoint tensors, checkpoint meta, context model, normalisers, device) -> a planner
    planner: Callable[..., Any]
    # the method's name in results, from the config (e.g. beta = 1: "udiffuser")
    method: Callable[[Any], str]


@dataclass(frozen=True)
class AgentSpec:
    name: str
    sections: tuple[str, ...]  # config sections the evaluated checkpoint depends on
    stages: tuple[tuple[str, Stage], ...]  # (CLI stage name, stage function) in training order
    load: Callable[..., Any]  # (cfg, run, seed, device) -> an evaluation.agent.Agent
    method: Callable[[Any], str]  # the method's name in results

    def stage(self, name: str) -> Stage | None:
        """The function of CLI stage `name` (pretrain / train), or None if the agent has none."""
        return dict(self.stages).get(name)
