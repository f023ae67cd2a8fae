"""Typed, frozen configuration of every stage, and the named presets.

Presets: `quick` (tiny, for tests), `cpu` (real results on a 2-core machine) and `paper`
(appendix H settings, for a GPU). `make_config(env, preset)` builds the defaults; the CLI
lets any field be overridden on top (e.g. `--planner.lam 0.5`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Literal

PRESETS = ("quick", "cpu", "paper")


@dataclass(frozen=True)
class DataConfig:
    episodes_per_task: int = 50  # expert training episodes per train task
    warm_start_episodes: int = 5  # episodes per test task and quality (only used to infer z)
    expert_noise: float = 0.0  # std of Gaussian noise on the expert's training-data actions
    expert_random_prob: float = 0.0  # chance per step that the expert's training data takes a uniform action
    medium_target: float = 0.5  # medium return sits this far from random to expert
    seed: int = 12345  # collection seed (independent of the training seed)


@dataclass(frozen=True)
class ContextConfig:
    h: int = 4  # transitions per context window
    z_dim: int = 64
    enc_hidden: int = 128
    model_hidden: int = 128
    # training-task data the context model learns from; the paper's Table 8 "mixed" setting, which
    # also makes z robust to medium / random warm-start data at meta-test time
    train_qualities: tuple[str, ...] = ("expert", "medium", "random")
    max_windows: int = 32  # windows aggregated into one z during pretraining (1..max drawn per batch)
    targets_per_task: int = 16  # transitions each z must explain
    batch_tasks: int = 64
    steps: int = 8000
    lr: float = 1e-3  # the paper's 2e-4 is for its 1000 epochs; the cpu budget needs faster steps


@dataclass(frozen=True)
class DiffusionConfig:
    horizon: int = 4  # H
    n_steps: int = 20  # K
    schedule: Literal["cosine", "linear"] = "cosine"
    predict_epsilon: bool = False
    beta: float = 0.3  # context dropout (beta = 1: unconditional, the paper's UDiffuser)
    dim: int = 32
    dim_mults: tuple[int, ...] = (1, 2)
    action_weight: float = 10.0  # loss weight of the first action (the one executed)
    batch_size: int = 128
    steps: int = 12000
    lr: float = 1e-3
    ema_decay: float = 0.995
    ema_every: int = 10
    ema_start: int = 500
    z_bank: int = 64  # contexts per train task, each from a random set of windows, to condition on
    z_windows: int = 8  # windows per bank context


@dataclass(frozen=True)
class PlannerConfig:
    solver: Literal["ddpm", "ddim"] = "ddpm"
    sample_steps: int | None = None  # DDIM steps (None: all K)
    omega: float = 1.2  # classifier-free guidance weight
    guide_scale: float = 1.0  # scale of the dual guide (0: no classifier guidance)
    lam: float = 0.5  # lambda, weight of the dynamics guide relative to the reward guide
    t_stopgrad: int = 2
    guide_on: Literal["x0", "xk"] = "x0"
    guide_space: Literal["eps", "x0"] = "eps"  # eps: paper eq. 8; x0: shift the x0 estimate directly
    n_candidates: int = 4  # plans per step; the one with the highest predicted return is executed
    temperature: float = 1.0
    clip_denoised: float | None = 5.0


@dataclass(frozen=True)
class EvalConfig:
    warm_starts: tuple[str, ...] = ("expert", "medium", "random")
    episodes_per_task: int = 3
    context_windows: int = 32  # windows of warm-start data aggregated into a test task's z


@dataclass(frozen=True)
class Config:
    env: str = "point-robot"
    preset: str = "cpu"
    seeds: tuple[int, ...] = (0,)
    device: str = "cpu"  # "cpu", "cuda", "cuda:1", ... or "auto"
    threads: int = 0  # torch CPU threads (0: torch's default)
    data: DataConfig = field(default_factory=DataConfig)
    context: ContextConfig = field(default_factory=ContextConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    def section_hash(self, *names: str) -> str:
        """Hash of the named sections plus the env: a checkpoint records what it was trained with."""
        d = self.to_json()
        blob = json.dumps({"env": self.env, **{n: d[n] for n in names}}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _replace(cfg, **kw):
    return dataclasses.replace(cfg, **kw)


def make_config(env: str = "point-robot", preset: str = "cpu") -> Config:
    """The defaults of `preset` for `env`."""
    from metadiffuser.envs import get_family

    get_family(env)  # fail early on an unknown env name
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {PRESETS}")
    cfg = Config(env=env, preset=preset)
    if preset == "quick":
        cfg = _replace(
            cfg,
            data=_replace(cfg.data, episodes_per_task=4, warm_start_episodes=2),
            context=_replace(cfg.context, steps=60, batch_tasks=16, enc_hidden=32, model_hidden=32, max_windows=4),
            diffusion=_replace(cfg.diffusion, steps=60, batch_size=32, dim=8, n_steps=5, z_bank=4, ema_start=10, ema_every=5),
            planner=_replace(cfg.planner, n_candidates=2, t_stopgrad=1),
            eval=_replace(cfg.eval, episodes_per_task=1, context_windows=4),
        )
    elif preset == "paper":
        cfg = _replace(
            cfg,
            data=_replace(cfg.data, episodes_per_task=200),
            context=_replace(cfg.context, steps=100_000, batch_tasks=64, lr=2e-4, model_hidden=256),
            diffusion=_replace(cfg.diffusion, n_steps=100, steps=1_000_000, batch_size=32, lr=2e-4, dim_mults=(1, 2, 4), ema_start=2000),
            planner=_replace(cfg.planner, n_candidates=64),
            eval=_replace(cfg.eval, episodes_per_task=5),
        )
    return cfg


def config_from_json(d: dict) -> Config:
    """Rebuild a Config from `config.json`, rejecting unknown keys with their names."""

    def build(cls, data: dict):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(data) - set(fields)
        if unknown:
            raise ValueError(f"unknown config key(s) for {cls.__name__}: {', '.join(sorted(unknown))}")
        sub = {"data": DataConfig, "context": ContextConfig, "diffusion": DiffusionConfig, "planner": PlannerConfig, "eval": EvalConfig}
        kw = {}
        for name, value in data.items():
            if cls is Config and name in sub:
                kw[name] = build(sub[name], value)
            elif isinstance(value, list):
                kw[name] = tuple(value)
            else:
                kw[name] = value
        return cls(**kw)

    return build(Config, d)
