"""The one registry of methods: agents, plan generators and context encoders, by config name.

    agent              planner (MetaDiffuser & co., methods/planner_agent.py), prompt-dt,
                       focal, corro (the TD baselines, methods/td_agent.py)
    diffusion.generator  diffusion, cvae (CVAE-Planner)           methods/generators.py
    context.encoder    learned, corro (Ours+CORRO), focal, gt (Ours+GT)  methods/encoders.py

Adding an agent: write its module (training stages, a loader returning an evaluation.agent.Agent,
an AgentSpec) and add one line to AGENTS; its name must also join the `agent` Literal in config.py
(tests/test_registry.py checks that both agree). The pipeline, the CLI and evaluation look methods
up here and never compare names themselves.
"""

from __future__ import annotations

from metadiffuser.config import Config
from metadiffuser.methods import encoders, generators, planner_agent, prompt_dt_agent, td_agent
from metadiffuser.methods.specs import AgentSpec, EncoderSpec, GeneratorSpec

AGENTS: dict[str, AgentSpec] = {spec.name: spec for spec in (planner_agent.AGENT, prompt_dt_agent.AGENT, td_agent.FOCAL, td_agent.CORRO)}
GENERATORS: dict[str, GeneratorSpec] = {spec.name: spec for spec in (generators.DIFFUSION, generators.CVAE)}
ENCODERS: dict[str, EncoderSpec] = {spec.name: spec for spec in (encoders.LEARNED, encoders.CORRO, encoders.FOCAL, encoders.GROUND_TRUTH)}


def _lookup(table: dict, kind: str, name: str):
    if name not in table:
        raise ValueError(f"unknown {kind} {name!r}; known: {', '.join(sorted(table))}")
    return table[name]


def agent_of(cfg: Config) -> AgentSpec:
    return _lookup(AGENTS, "agent", cfg.agent)


def generator_of(cfg: Config) -> GeneratorSpec:
    return _lookup(GENERATORS, "diffusion.generator", cfg.diffusion.generator)


def encoder_of(cfg: Config) -> EncoderSpec:
    return _lookup(ENCODERS, "context.encoder", cfg.context.encoder)


def method_name(cfg: Config) -> str:
    """The method's name in results (metadiffuser, udiffuser, cvae-planner, prompt-dt, ...)."""
    return agent_of(cfg).method(cfg)
