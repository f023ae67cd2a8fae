"""The planner agent's interchangeable parts by config name: plan generators and context encoders.

    diffusion.generator  diffusion, cvae (CVAE-Planner)                 methods/generators.py
    context.encoder      learned, corro (Ours+CORRO), focal, gt (Ours+GT) methods/encoders.py

Kept apart from the agent registry so that the agents' own modules can look their parts up without
importing the registry that lists them (no import loop).
"""

from __future__ import annotations

from typing import TypeVar

import torch

from metadiffuser.config import Config
from metadiffuser.context.models import ContextModel
from metadiffuser.data.normalizer import TrajectoryNormalizers
from metadiffuser.loading import load_context
from metadiffuser.methods import encoders, generators
from metadiffuser.methods.specs import EncoderSpec, GeneratorSpec
from metadiffuser.runs import RunDir

T = TypeVar("T")

GENERATORS: dict[str, GeneratorSpec] = {spec.name: spec for spec in (generators.DIFFUSION, generators.CVAE)}
ENCODERS: dict[str, EncoderSpec] = {spec.name: spec for spec in (encoders.LEARNED, encoders.CORRO, encoders.FOCAL, encoders.GROUND_TRUTH)}


def lookup(table: dict[str, T], kind: str, name: str) -> T:
    if name not in table:
        raise ValueError(f"unknown {kind} {name!r}; known: {', '.join(sorted(table))}")
    return table[name]


def generator_of(cfg: Config) -> GeneratorSpec:
    return lookup(GENERATORS, "diffusion.generator", cfg.diffusion.generator)


def encoder_of(cfg: Config) -> EncoderSpec:
    return lookup(ENCODERS, "context.encoder", cfg.context.encoder)


def context_of(cfg: Config, run: RunDir, seed: int, device: torch.device, name: str = "context") -> tuple[ContextModel, TrajectoryNormalizers]:
    """The run's context model `seed_<s>/<name>.safetensors`, built with the config's encoder."""
    return load_context(cfg, run, seed, device, encoder_of(cfg).build, name)
