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


# Fields added after runs already existed, with the value that means "as before": at that value
# they are left out of checkpoint hashes and stored settings, so older runs stay valid.
LATE_FIELDS: dict[str, dict] = {
    "data": {"experts_dir": ""},
    "context": {"encoder": "learned", "corro_negatives": 16, "corro_temperature": 0.1},
    "diffusion": {"generator": "diffusion", "cvae_latent": 16, "cvae_hidden": 256, "cvae_kl_weight": 0.1},
}


@dataclass(frozen=True)
class DataConfig:
    episodes_per_task: int = 50  # expert training episodes per train task
    warm_start_episodes: int = 5  # episodes per test task and quality (only used to infer z)
    expert_noise: float = 0.0  # std of Gaussian noise on the expert's training-data actions
    expert_random_prob: float = 0.0  # chance per step that the expert's training data takes a uniform action
    experts_dir: str = ""  # MuJoCo families: folder of <env>/{expert,medium}.safetensors ("": the shipped ones)
    medium_target: float = 0.5  # medium return sits this far from random to expert
    seed: int = 12345  # collection seed (independent of the training seed)


@dataclass(frozen=True)
class ContextConfig:
    # learned: the paper's E (eq. 1); gt: the task's true parameters as z (Ours+GT); corro: a
    # CORRO-style contrastive encoder (Ours+CORRO), R and P then fit on its z
    encoder: Literal["learned", "gt", "corro"] = "learned"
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
    corro_negatives: int = 16  # encoder = corro: relabelled negatives per anchor
    corro_temperature: float = 0.1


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
    # the plan generator: the conditional diffusion model, or the paper's CVAE-Planner baseline
    # (same windows, z bank, batch, steps and lr; the fields below apply to it only)
    generator: Literal["diffusion", "cvae"] = "diffusion"
    cvae_latent: int = 16
    cvae_hidden: int = 256
    cvae_kl_weight: float = 0.1


@dataclass(frozen=True)
class PlannerConfig:
    solver: Literal["ddpm", "ddim", "dpm++2m"] = "ddpm"
    sample_steps: int | None = None  # DDIM / DPM-Solver++ steps (None: all K)
    eta: float = 0.0  # DDIM stochasticity (0: deterministic, 1: DDPM-like)
    replan_from: float = 0.0  # warm start: re-noise the previous plan to this fraction of K and denoise from there (0: off)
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
class PromptDTConfig:
    """The Prompt-DT baseline (agent = "prompt-dt"). The defaults are the cpu preset: the
    original's depth, heads, context and prompt at half its width (128), ~0.07 s a step on one
    core; the `paper` preset restores the original's width, batch, steps and lr."""

    embed_dim: int = 64
    n_layer: int = 3
    n_head: int = 1
    context: int = 20  # K: steps of history the transformer sees
    prompt_len: int = 5  # steps of the task's stored trajectory prepended as the prompt
    dropout: float = 0.1
    batch_size: int = 16
    steps: int = 5000
    lr: float = 3e-4  # the original's 1e-4 is for 20x the steps
    warmup_steps: int = 500
    weight_decay: float = 1e-4


@dataclass(frozen=True)
class Config:
    env: str = "point-robot"
    preset: str = "cpu"
    # planner: MetaDiffuser and its ablations / generators; prompt-dt: the Prompt-DT baseline
    agent: Literal["planner", "prompt-dt"] = "planner"
    seeds: tuple[int, ...] = (0,)
    device: str = "cpu"  # "cpu", "cuda", "cuda:1", ... or "auto"
    threads: int = 0  # torch CPU threads (0: torch's default)
    workers: int = 1  # processes that collect datasets side by side (the data do not depend on it)
    save_every: int = 1000  # training steps between resumable checkpoints of a stage in progress
    data: DataConfig = field(default_factory=DataConfig)
    context: ContextConfig = field(default_factory=ContextConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    prompt_dt: PromptDTConfig = field(default_factory=PromptDTConfig)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    def section(self, name: str) -> dict:
        """One section as a dict, without late-added fields that sit at their neutral value."""
        d = dataclasses.asdict(getattr(self, name))
        for key, neutral in LATE_FIELDS.get(name, {}).items():
            if d.get(key) == neutral:
                d.pop(key)
        return d

    def section_hash(self, *names: str) -> str:
        """Hash of the named sections plus the env: a checkpoint records what it was trained with."""
        blob = json.dumps({"env": self.env, **{n: self.section(n) for n in names}}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _replace(cfg, **kw):
    return dataclasses.replace(cfg, **kw)


@dataclass(frozen=True)
class FamilySettings:
    """The per-environment choices of the paper (appendix H and the ablation tables' settings
    that give its headline numbers): h, H, K, beta, omega, lambda."""

    h: int
    horizon: int
    n_steps: int
    beta: float
    omega: float
    lam: float


PAPER_SETTINGS: dict[str, FamilySettings] = {
    "point-robot": FamilySettings(h=4, horizon=4, n_steps=100, beta=0.3, omega=1.2, lam=0.5),
    "cheetah-vel": FamilySettings(h=10, horizon=16, n_steps=100, beta=0.3, omega=1.6, lam=1.0),
    "cheetah-dir": FamilySettings(h=10, horizon=16, n_steps=100, beta=0.0, omega=2.0, lam=0.5),
    "ant-dir": FamilySettings(h=10, horizon=32, n_steps=100, beta=0.2, omega=1.4, lam=1.0),
    "hopper-param": FamilySettings(h=20, horizon=32, n_steps=50, beta=0.1, omega=2.0, lam=2.0),
    "walker-param": FamilySettings(h=20, horizon=32, n_steps=100, beta=0.2, omega=1.8, lam=2.0),
}
PAPER_SETTINGS["point-robot-square"] = PAPER_SETTINGS["point-robot"]
for _name in ("ant-dir", "hopper-param", "walker-param"):  # the PEARL variants take the paper's settings too
    PAPER_SETTINGS[f"{_name}-pearl"] = PAPER_SETTINGS[_name]
# Meta-World: the paper gives no settings; ours, by analogy with its 200-step MuJoCo families
for _name in ("metaworld-reach", "metaworld-push", "metaworld-pick-place"):
    PAPER_SETTINGS[_name] = FamilySettings(h=10, horizon=16, n_steps=100, beta=0.2, omega=1.4, lam=1.0)


def _apply_family(cfg: Config, fs: FamilySettings, n_steps: int | None = None) -> Config:
    return _replace(
        cfg,
        context=_replace(cfg.context, h=fs.h),
        diffusion=_replace(cfg.diffusion, horizon=fs.horizon, beta=fs.beta, n_steps=n_steps or fs.n_steps),
        planner=_replace(cfg.planner, omega=fs.omega, lam=fs.lam),
    )


def _mujoco_cpu(cfg: Config, n_train_tasks: int) -> Config:
    """MuJoCo families on 2 CPU cores: 200-step episodes and 16-32-step plans need a deeper
    U-Net (three levels) and more steps than Point-Robot, and fewer episodes per task (20; 100
    for Cheetah-Dir's two tasks); about an hour per seed here (collect ~5 min, pretrain ~5,
    train ~35, evaluate ~5-15)."""
    return _replace(
        cfg,
        data=_replace(cfg.data, episodes_per_task=20 if n_train_tasks >= 10 else 100, warm_start_episodes=5, expert_noise=0.1),
        context=_replace(cfg.context, steps=6000, max_windows=32, targets_per_task=32),
        diffusion=_replace(cfg.diffusion, dim=32, dim_mults=(1, 2, 4), batch_size=64, steps=30_000, lr=5e-4, ema_start=1000, z_windows=16),
        eval=_replace(cfg.eval, episodes_per_task=3, context_windows=64),
    )


def _metaworld_cpu(cfg: Config) -> Config:
    """Meta-World ML1 on 2 CPU cores: 500-step episodes of a 39-D robot, 50 train goals. Few
    episodes per goal (4 per quality; the scripted expert with 0.1 action noise), 2 test
    episodes per goal, half the MuJoCo preset's training steps (the 39-D robot's plans cost
    ~1.6x a Cheetah's per step); collect ~7 CPU-minutes, train ~30, evaluate ~5 per quality."""
    mj = _mujoco_cpu(cfg, n_train_tasks=50)
    return _replace(
        mj,
        data=_replace(mj.data, episodes_per_task=4, warm_start_episodes=2, expert_noise=0.1),
        context=_replace(mj.context, steps=4000),
        diffusion=_replace(mj.diffusion, steps=15_000),
        eval=_replace(mj.eval, episodes_per_task=2, context_windows=64),
    )


def make_config(env: str = "point-robot", preset: str = "cpu") -> Config:
    """The defaults of `preset` for `env`."""
    from metadiffuser.envs import get_family

    family = get_family(env)  # fail early on an unknown env name
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {PRESETS}")
    mujoco = getattr(family, "learned_experts", False)
    long = family.episode_length >= 200  # the MuJoCo and Meta-World families
    fs = PAPER_SETTINGS.get(env)
    cfg = Config(env=env, preset=preset)
    if preset == "quick":
        cfg = _replace(
            cfg,
            data=_replace(cfg.data, episodes_per_task=4 if not long else (1 if len(family.train_tasks()) > 40 else 2), warm_start_episodes=2 if not long else 1),
            context=_replace(cfg.context, steps=60, batch_tasks=16, enc_hidden=32, model_hidden=32, max_windows=4),
            diffusion=_replace(cfg.diffusion, steps=60, batch_size=32, dim=8, n_steps=5, z_bank=4, ema_start=10, ema_every=5),
            planner=_replace(cfg.planner, n_candidates=2, t_stopgrad=1),
            eval=_replace(cfg.eval, episodes_per_task=1, context_windows=4),
            prompt_dt=_replace(cfg.prompt_dt, embed_dim=16, n_layer=1, steps=20, batch_size=8, warmup_steps=5),
        )
        if long and fs is not None:  # the family's h and H at tiny width, so shapes are exercised
            cfg = _replace(cfg, context=_replace(cfg.context, h=fs.h), diffusion=_replace(cfg.diffusion, horizon=fs.horizon, dim_mults=(1, 2, 4)))
    elif preset == "cpu":
        if env.startswith("metaworld-"):
            cfg = _apply_family(_metaworld_cpu(cfg), fs, n_steps=20)
        elif mujoco:
            cfg = _mujoco_cpu(cfg, len(family.train_tasks()))
            if fs is not None:
                cfg = _apply_family(cfg, fs, n_steps=20)
    elif preset == "paper":
        cfg = _replace(
            cfg,
            data=_replace(cfg.data, episodes_per_task=200 if not mujoco else 50),
            context=_replace(cfg.context, steps=100_000, batch_tasks=64, lr=2e-4, model_hidden=256),
            diffusion=_replace(cfg.diffusion, steps=1_000_000, batch_size=32, lr=2e-4, dim_mults=(1, 2, 4), ema_start=2000),
            planner=_replace(cfg.planner, n_candidates=64),
            eval=_replace(cfg.eval, episodes_per_task=5),
            prompt_dt=_replace(cfg.prompt_dt, embed_dim=128, steps=100_000, lr=1e-4, warmup_steps=10_000),
        )
        if fs is not None:
            cfg = _apply_family(cfg, fs)
    return cfg


def config_from_json(d: dict) -> Config:
    """Rebuild a Config from `config.json`, rejecting unknown keys with their names."""

    def build(cls, data: dict):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(data) - set(fields)
        if unknown:
            raise ValueError(f"unknown config key(s) for {cls.__name__}: {', '.join(sorted(unknown))}")
        sub = {
            "data": DataConfig,
            "context": ContextConfig,
            "diffusion": DiffusionConfig,
            "planner": PlannerConfig,
            "eval": EvalConfig,
            "prompt_dt": PromptDTConfig,
        }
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


def with_overrides(cfg: Config, overrides: dict) -> Config:
    """`cfg` with dotted-key overrides applied, e.g. {"planner.lam": 0.5, "seeds": (0, 1)};
    an unknown key is an error that names it."""
    for key, value in overrides.items():
        section, _, name = key.partition(".")
        if not name:
            if section not in {f.name for f in dataclasses.fields(cfg)}:
                raise ValueError(f"unknown config key {key!r}")
            cfg = dataclasses.replace(cfg, **{section: value})
            continue
        sub = getattr(cfg, section, None)
        if sub is None or not dataclasses.is_dataclass(sub) or name not in {f.name for f in dataclasses.fields(sub)}:
            raise ValueError(f"unknown config key {key!r}")
        cfg = dataclasses.replace(cfg, **{section: dataclasses.replace(sub, **{name: value})})
    return cfg
