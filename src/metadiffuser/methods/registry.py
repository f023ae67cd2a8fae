"""The one registry of methods: agents, plan generators and context encoders, by config name.

    agent              planner (MetaDiffuser & co., methods/planner_agent.py), prompt-dt,
                       focal, corro (the TD baselines, methods/td_agent.py)
    diffusion.generator  diffusion, cvae (CVAE-Planner)           methods/generators.py  } listed in
    context.encoder    learned, corro (Ours+CORRO), focal, gt (Ours+GT)  methods/encoders.py  } methods/components.py

Adding an agent: write its module (training stages, a loader returning an evaluation.agent.Agent,
an AgentSpec) and add one line to AGENTS; its name must also join the `agent` Literal in config.py
(tests/test_registry.py checks that both agree). tests/test_toy_agent.py is a complete example. The pipeline and the CLI look methods up here and
never compare names themselves; evaluation is handed what it needs (the agent, its config sections).
"""

from __future__ import annotations

from pathlib import Path

import torch

from metadiffuser.config import Config, with_overrides
from metadiffuser.context.models import ContextModel
from metadiffuser.data.normalizer import TrajectoryNormalizers
from metadiffuser.envs import TaskFamily
from metadiffuser.evaluation.agent import Agent
from metadiffuser.methods import planner_agent, prompt_dt_agent, td_agent
from metadiffuser.methods.components import ENCODERS, GENERATORS, context_of, encoder_of, generator_of, lookup
from metadiffuser.methods.specs import AgentSpec
from metadiffuser.runs import RunDir, family_of, load_config
from metadiffuser.runtime import resolve_device

__all__ = ["AGENTS", "ENCODERS", "GENERATORS", "agent_of", "encoder_of", "generator_of", "load_agent", "method_name", "open_agent", "open_run"]

AGENTS: dict[str, AgentSpec] = {spec.name: spec for spec in (planner_agent.AGENT, prompt_dt_agent.AGENT, td_agent.FOCAL, td_agent.CORRO)}


def agent_of(cfg: Config) -> AgentSpec:
    return lookup(AGENTS, "agent", cfg.agent)


def load_agent(cfg: Config, run: RunDir, seed: int, device: torch.device) -> Agent:
    """What `evaluate` rolls out, built by the config's agent entry."""
    agent: Agent = agent_of(cfg).load(cfg, run, seed, device)
    return agent


def open_agent(path: Path, seed: int, snapshot: int = 0) -> tuple[RunDir, Config, TaskFamily, Agent]:
    """(run, config, family, agent) of an existing run, the agent on the config's device: what
    tools that inspect a trained planner (bench/planner) start from. `snapshot` > 0 plans with the
    generator as it was after that many training steps (a snapshot the run kept)."""
    run = RunDir(path)
    cfg = load_config(run)
    if snapshot:
        cfg = with_overrides(cfg, {"eval.snapshot": snapshot})
    return run, cfg, family_of(cfg), load_agent(cfg, run, seed, resolve_device(cfg.device))


def open_run(path: Path, seed: int, device: str = "cpu", context: str = "context") -> tuple[RunDir, Config, TaskFamily, ContextModel, TrajectoryNormalizers]:
    """(run, config, family, context model, normalisers) of an existing run: what tools that
    inspect a trained run (bench/) start from; `context` names the checkpoint (a TD agent's
    encoder is `<agent>_context`)."""
    run = RunDir(path)
    cfg = td_agent.context_config(load_config(run), context)  # a TD agent's encoder was trained with the agent's own encoder
    model, norms = context_of(cfg, run, seed, resolve_device(device), name=context)
    return run, cfg, family_of(cfg), model, norms


def method_name(cfg: Config) -> str:
    """The method's name in results (metadiffuser, udiffuser, cvae-planner, prompt-dt, ...)."""
    return agent_of(cfg).method(cfg)
