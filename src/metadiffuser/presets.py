"""The named presets as data: dotted-key overrides of the config schema's defaults.

    quick   tiny networks and step counts, for tests (seconds)
    cpu     real results on a 2-core machine (the default)
    paper   appendix H's settings, for a GPU

`make_config(env, preset)` applies layers in order with `config.with_overrides`: the preset's
base layer, the layers for the family's kind (MuJoCo, Meta-World, few training tasks, ...), and
the paper's per-family choices (h, H, K, beta, omega, lambda) where the preset takes them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from metadiffuser.config import PRESETS, Config, with_overrides
from metadiffuser.envs import get_family
from metadiffuser.envs.base import TaskFamily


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

    def overrides(self, n_steps: int | None = None) -> dict:
        return {
            "context.h": self.h,
            "diffusion.horizon": self.horizon,
            "diffusion.beta": self.beta,
            "diffusion.n_steps": n_steps or self.n_steps,
            "planner.omega": self.omega,
            "planner.lam": self.lam,
        }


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

# Point-Robot's analytic expert is deterministic and every episode starts at the origin, so without
# noise all expert episodes of a task are one trajectory and the denoiser learns to ignore its noisy
# input (and the dual guide with it). Noise on the desired step (before the clip: saturated steps stay
# saturated) makes every episode differ at a cost of 0.07 in the expert data's mean return (-4.02 vs
# -3.94 over 50 episodes of each train task; std 0.1 would cost 0.15). Point-Robot's cpu and paper
# presets take it; `--data.expert-noise 0` restores the earlier single-trajectory data.
ANALYTIC_EXPERT = {"data.expert_noise": 0.05}

CPU_DIFFUSION_STEPS = 20  # K of the cpu preset (the paper's K in {20, 50, 100}: Table 10 shows 20 costs little)

QUICK = {
    "data.episodes_per_task": 4,
    "data.warm_start_episodes": 2,
    "context.steps": 60,
    "context.batch_tasks": 16,
    "context.enc_hidden": 32,
    "context.model_hidden": 32,
    "context.max_windows": 4,
    "diffusion.steps": 60,
    "diffusion.batch_size": 32,
    "diffusion.dim": 8,
    "diffusion.n_steps": 5,
    "diffusion.z_bank": 4,
    "diffusion.ema_start": 10,
    "diffusion.ema_every": 5,
    "planner.n_candidates": 2,
    "planner.t_stopgrad": 1,
    "eval.episodes_per_task": 1,
    "eval.context_windows": 4,
    "prompt_dt.embed_dim": 16,
    "prompt_dt.n_layer": 1,
    "prompt_dt.steps": 20,
    "prompt_dt.batch_size": 8,
    "prompt_dt.warmup_steps": 5,
    "td.hidden": 16,
    "td.batch_size": 32,
    "td.behavior_steps": 10,
    "td.steps": 20,
    "td.z_bank": 4,
}
# 200- and 500-step families (MuJoCo, Meta-World): fewer episodes, and the family's h and H at tiny
# width so that the real shapes are exercised
QUICK_LONG = {"data.episodes_per_task": 2, "data.warm_start_episodes": 1}
QUICK_MANY_TASKS = {"data.episodes_per_task": 1}  # Meta-World's 50 training goals

# MuJoCo families on 2 CPU cores: 200-step episodes and 16-32-step plans need a deeper U-Net (three
# levels) and more steps than Point-Robot, and fewer episodes per task. Cost on one of this machine's
# cores (docs/results/ant-dir.md, docs/results/cheetah-vel.md): Cheetah-Vel (H = 16, SHORT_PLAN_CPU
# below) ~35 min per seed, Ant-Dir (H = 32) ~3.5 h with this dict's U-Net (collect 9 min once per family, pretrain 12,
# diffusion 30k steps 2.1 h at 4-6 steps/s, evaluation ~23 min per warm start with DDPM, ~11 with DDIM 10 steps), ~1.5 h
# with LONG_PLAN_CPU's transformer below (its 15k steps ~26 min).
MUJOCO_CPU = {
    "data.episodes_per_task": 20,
    "data.warm_start_episodes": 5,
    "data.expert_noise": 0.1,
    "context.steps": 6000,
    "context.max_windows": 32,
    "context.targets_per_task": 32,
    "diffusion.dim": 32,
    "diffusion.dim_mults": (1, 2, 4),
    "diffusion.batch_size": 64,
    "diffusion.steps": 30_000,
    "diffusion.lr": 5e-4,
    "diffusion.ema_start": 1000,
    "diffusion.z_windows": 16,
    "eval.episodes_per_task": 3,
    "eval.context_windows": 64,
    # deterministic DDIM, 10 of K = 20 steps: as good as DDPM or better on every MuJoCo family at under half
    # the evaluation cost (Cheetah-Vel, 3 seeds: -40.7 against -46.9 at 0.85-1.16 s per batched env step
    # against 2.3-2.5; Ant-Dir seed 0: 315.6 against 314.7 at 2.6 s against 4.1; docs/results/planner-cost.md)
    "planner.solver": "ddim",
    "planner.sample_steps": 10,
}
FEW_TASKS_CPU = {"data.episodes_per_task": 100}  # Cheetah-Dir's two tasks
# MuJoCo families that plan 16 steps ahead (Cheetah-Vel, Cheetah-Dir): a two-level U-Net (a third level
# would work on windows of 4 steps) at twice the learning rate, warmed up over 500 steps and decayed along a
# cosine to 0.1x at its last step, for 20k steps. On Cheetah-Vel it ends at -42.1 +- 1.6 over 3 seeds in
# ~670 core-seconds per seed (one thread beside one job), against the three-level 30k-step recipe's -40.7
# in ~1980 on the same clock: a third of the cost for ~1.4 of return; batch 128 for 10k steps scores the same
# (-41.3 / -42.2, seeds 0 / 1) in 460-540, not switched because the published H = 16 tables ran this recipe
# (docs/results/training-cost.md). At H = 32 (Ant-Dir) the same schedule trails the constant rate at equal
# core-time, so the longer plans take LONG_PLAN_CPU below.
SHORT_PLAN_CPU = {
    "diffusion.dim_mults": (1, 2),
    "diffusion.steps": 20_000,
    "diffusion.lr": 1e-3,
    "diffusion.lr_schedule": "cosine",
    "diffusion.warmup_steps": 500,
}
SHORT_PLAN_HORIZON = 16  # plans this short or shorter take SHORT_PLAN_CPU on the MuJoCo families
# MuJoCo families that plan further ahead (Ant-Dir, Hopper-Param, Walker-Param: H = 32): the plan transformer
# (64 wide, 4 blocks, 4 heads; nn/plan_transformer.py) for 15k steps at MUJOCO_CPU's constant 5e-4. On Ant-Dir it
# scores 345.9 / 337.7 at 15k steps in ~1540 core-seconds per seed (seeds 0 / 1), against the three-level U-Net's
# 225.1 / 206.3 at equal core-time (its 10k snapshots) and 315.6 at its 30k steps (seed 0, ~6000 core-seconds):
# the transformer's matrix products cost ~0.7x a U-Net step on this CPU and learn faster per step
# (docs/results/training-cost.md). Hopper and Walker take it by horizon, unmeasured there.
LONG_PLAN_CPU = {
    "diffusion.network": "transformer",
    "diffusion.tf_width": 64,
    "diffusion.tf_depth": 4,
    "diffusion.tf_heads": 4,
    "diffusion.steps": 15_000,
}
# Meta-World ML1 on 2 CPU cores: 500-step episodes of a 39-D robot, 50 train goals. Few episodes per
# goal (4 per quality; the scripted expert with 0.1 action noise), 2 test episodes per goal, half the
# MuJoCo preset's training steps (the 39-D robot's plans cost ~1.6x a Cheetah's per step); collect ~7
# CPU-minutes, train ~30, evaluate ~5 per quality. It keeps the three-level U-Net at H = 16: the MuJoCo H = 16
# recipe (SHORT_PLAN_CPU) scores 4366.5 on reach against its 4605.2 at 0.8x the core-time (seed 0,
# docs/results/training-cost.md).
METAWORLD_CPU = {
    **MUJOCO_CPU,
    "data.episodes_per_task": 4,
    "data.warm_start_episodes": 2,
    "context.steps": 4000,
    "diffusion.steps": 15_000,
    "eval.episodes_per_task": 2,
    # stochastic sampling: deterministic DDIM fails on Meta-World push even on a training goal where DDPM
    # succeeds (docs/results/metaworld.md)
    "planner.solver": "ddpm",
    "planner.sample_steps": None,
}

PAPER = {
    "data.episodes_per_task": 200,
    "context.steps": 100_000,
    "context.batch_tasks": 64,
    "context.lr": 2e-4,
    "context.model_hidden": 256,
    "diffusion.steps": 1_000_000,
    "diffusion.batch_size": 32,
    "diffusion.lr": 2e-4,
    "diffusion.dim_mults": (1, 2, 4),
    "diffusion.ema_start": 2000,
    "planner.n_candidates": 64,
    "eval.episodes_per_task": 5,
    "prompt_dt.embed_dim": 128,
    "prompt_dt.steps": 100_000,
    "prompt_dt.lr": 1e-4,
    "prompt_dt.warmup_steps": 10_000,
    # FOCAL-ICLR's defaults (configs/default.py): 3 x 256 networks, batch 256, lr 3e-4, alpha from 500
    # by its dual update towards a KL of 0.05 (at most 2000); per env below
    "td.hidden": 256,
    "td.layers": 3,
    "td.behavior_steps": 50_000,
    "td.alpha": 500.0,
    "td.alpha_lr": 1.0,
    "td.target_divergence": 0.05,
    "td.alpha_max": 2000.0,
    "td.reward_scale": 5.0,
    "td.steps": 1_000_000,  # num_iterations 500 x num_train_steps_per_itr 2000
}
PAPER_MUJOCO = {"data.episodes_per_task": 50}
# FOCAL-ICLR's per-env configs (configs/<env>.json): training steps = 500 iterations x
# num_train_steps_per_itr, reward_scale, alpha_init / alpha_max where the env sets them
PAPER_TD: dict[str, dict[str, Any]] = {
    "point-robot": {"td.steps": 500_000, "td.reward_scale": 100.0},
    "cheetah-vel": {"td.steps": 100_000, "td.alpha": 50.0, "td.alpha_max": 2000.0},
    "cheetah-dir": {},
    "ant-dir": {"td.steps": 2_000_000, "td.alpha": 1e6, "td.alpha_max": 5e6},
    "hopper-param": {"td.steps": 2_000_000},
    "walker-param": {"td.steps": 2_000_000, "td.alpha": 50.0, "td.alpha_max": 1e4},
}
PAPER_TD["point-robot-square"] = PAPER_TD["point-robot"]
for _name in ("ant-dir", "hopper-param", "walker-param"):
    PAPER_TD[f"{_name}-pearl"] = PAPER_TD[_name]


def preset_layers(env: str, preset: str) -> list[dict]:
    """The override layers of `preset` for `env`, in the order they apply: the suite's, then what
    the family itself declares, in every preset (observations E must not see, CORRO's set size)."""

    family = get_family(env)  # fail early on an unknown env name
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {PRESETS}")
    own: dict[str, Any] = {}
    if family.task_irrelevant_obs:
        own["context.hidden_obs"] = family.task_irrelevant_obs
    if family.corro_set_size != 1:
        own["context.corro_set_size"] = family.corro_set_size
    return _suite_layers(env, family, preset) + ([own] if own else [])


def _suite_layers(env: str, family: TaskFamily, preset: str) -> list[dict]:
    long = family.suite in ("mujoco", "metaworld")  # episodes of hundreds of steps
    fs = PAPER_SETTINGS.get(env)
    n_train = len(family.train_tasks())
    if preset == "quick":
        layers: list[dict[str, Any]] = [QUICK]
        if long:
            layers += [QUICK_LONG] + ([QUICK_MANY_TASKS] if n_train > 40 else [])
            if fs is not None:
                layers.append({"context.h": fs.h, "diffusion.horizon": fs.horizon, "diffusion.dim_mults": (1, 2, 4)})
        return layers
    analytic = [ANALYTIC_EXPERT] if family.suite == "toy" else []  # Point-Robot's expert
    paper_settings = [fs.overrides(CPU_DIFFUSION_STEPS if preset == "cpu" else None)] if fs else []
    if preset == "cpu":
        if family.suite == "metaworld":
            return [METAWORLD_CPU, *paper_settings]
        if family.suite == "mujoco":
            by_horizon = [] if fs is None else [SHORT_PLAN_CPU if fs.horizon <= SHORT_PLAN_HORIZON else LONG_PLAN_CPU]
            return [MUJOCO_CPU] + ([FEW_TASKS_CPU] if n_train < 10 else []) + paper_settings + by_horizon
        return analytic  # Point-Robot: the schema's defaults plus diverse expert data
    return [PAPER] + analytic + ([PAPER_MUJOCO] if family.suite == "mujoco" else []) + paper_settings + [PAPER_TD.get(env, {})]


def make_config(env: str = "point-robot", preset: str = "cpu") -> Config:
    """The defaults of `preset` for `env`."""
    cfg = Config(env=env, preset=preset)
    for layer in preset_layers(env, preset):
        cfg = with_overrides(cfg, layer)
    return cfg
