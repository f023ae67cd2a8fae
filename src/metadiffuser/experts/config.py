"""The expert trainer's settings: ExpertConfig, what a resumed run must share, each family's recipe."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class ExpertConfig:
    env: str = "cheetah-vel"
    steps: int = 300_000
    hidden: tuple[int, ...] = (128, 128)  # SB3 default 256x256 updates ~2x slower on CPU
    batch_size: int = 256
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    learning_starts: int = 5_000
    eval_every: int = 10_000  # evaluate, snapshot the actor and checkpoint every this many steps
    seed: int = 0
    device: str = "auto"
    threads: int = 1
    backend: str = "sb3"  # "sbx" (JAX, faster on CPU) or "sb3"; the shipped experts record theirs
    # Training-time shaping only (evaluation and export use the benchmark's reward): "healthy" ends a
    # training episode when Gymnasium's health check fails and pays +1 per healthy step, so that a
    # benchmark without termination (CORRO's Hopper) does not teach the expert to dive and crawl.
    train_shaping: str = ""
    # Which tasks the training episodes are drawn from: "sampled", a fresh draw from the family's task
    # distribution every episode (one expert for any task); "family", the family's own 40 tasks in
    # turn (train and test, as the paper's per-task experts and its Oracle were trained). A 41-D
    # continuous space of Hopper dynamics is far harder to cover than 40 of its points.
    task_pool: str = "sampled"
    # SAC's entropy coefficient: "auto" (tuned to a target entropy, SB3's default) or a fixed number
    # such as "0.2" (CORRO's expert scripts: alpha 0.2, no tuning).
    ent_coef: str = "auto"
    # Gradient steps per `train_freq` env steps: 1 / 1 is one update per env step; CORRO's scripts
    # collect 2 episodes, then update 200 times (one update per 2 env steps: train_freq 2).
    train_freq: int = 1
    gradient_steps: int = 1
    # The learner (SBX only beyond "sac"): "crossq", batch-renormalised critics and no target network
    # (Bhatt et al., 2024); "tqc", truncated quantile critics. `critic_hidden` sizes the critics apart
    # from the actor (empty: as `hidden`); `layer_norm` and `dropout` on the critics with
    # `gradient_steps` > `train_freq` is DroQ's high update-to-data recipe. CrossQ's batch renorm
    # uses plain batch statistics for its first `renorm_warmup` updates.
    algo: str = "sac"
    critic_hidden: tuple[int, ...] = ()
    layer_norm: bool = False
    dropout: float = 0.0
    renorm_warmup: int = 100_000
    # A per-task expert: every training episode is the family's task `task` (Task.index, 0..39) and
    # evaluations are on that task; -1 trains on `task_pool`. `init_from`, an `expert train` run
    # directory, starts the learner from that run's last state (actor, critics, entropy coefficient,
    # not its replay buffer): a per-task fine-tune of the conditioned expert, as the paper's per-task
    # SAC experts are approached on this machine's budget.
    task: int = -1
    init_from: str = ""

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown SAC backend {self.backend!r}; choose from {BACKENDS}")
        if self.train_shaping not in SHAPINGS:
            raise ValueError(f"unknown train_shaping {self.train_shaping!r}; choose from {SHAPINGS}")
        if self.task_pool not in TASK_POOLS:
            raise ValueError(f"unknown task_pool {self.task_pool!r}; choose from {TASK_POOLS}")
        sac_ent_coef(self.ent_coef)
        if self.train_freq < 1 or self.gradient_steps < 1:
            raise ValueError(f"train_freq and gradient_steps must be >= 1, got {self.train_freq} and {self.gradient_steps}")
        if self.algo not in ALGOS:
            raise ValueError(f"unknown expert algo {self.algo!r}; choose from {ALGOS}")
        sbx_only = {"algo": self.algo != "sac", "critic_hidden": bool(self.critic_hidden), "layer_norm": self.layer_norm, "dropout": self.dropout != 0.0}
        if self.backend != "sbx" and any(sbx_only.values()):
            raise ValueError(f"{[k for k, v in sbx_only.items() if v]} need --backend sbx (stable-baselines3 has plain SAC only)")
        if self.task < -1:
            raise ValueError(f"task must be a task index >= 0 or -1 (the pool), got {self.task}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")

    def identity(self) -> dict:
        """What a resumed run must share with the run it continues (it may train longer)."""
        return config_identity(self.to_json())


RESUMABLE_KEYS = ("steps", "eval_every", "threads", "device")
# What a stored config that predates a field meant by its absence.
LEGACY_DEFAULTS = {
    "backend": "sb3",
    "train_shaping": "",
    "task_pool": "sampled",
    "ent_coef": "auto",
    "train_freq": 1,
    "gradient_steps": 1,
    "algo": "sac",
    "critic_hidden": [],
    "layer_norm": False,
    "dropout": 0.0,
    "renorm_warmup": 100_000,
    "task": -1,
    "init_from": "",
}
BACKENDS = ("sb3", "sbx")
ALGOS = ("sac", "crossq", "tqc")
SHAPINGS = ("", "healthy")
TASK_POOLS = ("sampled", "family")


def sac_ent_coef(value: str) -> str | float:
    """ExpertConfig.ent_coef as the SAC libraries take it: "auto" (or "auto_<init>") or a positive float."""
    if value == "auto" or value.startswith("auto_"):
        return value
    try:
        alpha = float(value)
    except ValueError:
        alpha = -1.0
    if not alpha > 0:
        raise ValueError(f"ent_coef must be 'auto' or a positive number, got {value!r}")
    return alpha


def config_identity(d: dict) -> dict:
    """The identity of a stored config dict; configs written before backends (shapings, task pools,
    entropy and update settings) existed were SB3's (unshaped, sampled, auto entropy, 1 update per step)."""
    full = {**LEGACY_DEFAULTS, **d}
    return {k: v for k, v in json.loads(json.dumps(full)).items() if k not in RESUMABLE_KEYS}


def read_expert_config(out: Path) -> ExpertConfig:
    d: dict[str, Any] = json.loads((Path(out) / "expert_config.json").read_text())
    kwargs: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    return ExpertConfig(**kwargs)


# What each family's expert needs within this machine's budget (SAC ~55-65 steps/s per core).
# The shipped experts are the best evaluated snapshots of runs this long (Ant-Dir walks only after ~600k).
# The CORRO variants (the paper's Ant-Dir, Hopper-Param, Walker-Param) train with SBX.
DEFAULTS: dict[str, dict] = {
    "cheetah-vel": {"steps": 400_000},
    "cheetah-dir": {"steps": 400_000, "backend": "sbx"},
    "ant-dir": {"steps": 1_000_000, "backend": "sbx"},
    # Hopper-Param: a CrossQ expert conditioned on the task (best 207.9 at 120k; CORRO's SAC recipe reached
    # 164.5 at 580k, docs/results/experts.md#learners), which starts the per-task fine-tunes (TASK_DEFAULTS)
    # that the shipped expert is distilled from.
    "hopper-param": {
        "steps": 150_000,
        "backend": "sbx",
        "algo": "crossq",
        "hidden": (256, 256),
        "critic_hidden": (256, 256),
        "lr": 1e-3,
        "task_pool": "family",
    },
    # Walker-Param: CORRO's recipe and budget (1.2M steps): 286.9 +- 9.9 at 540k, against 272.8 +- 50.9 before
    "walker-param": {"steps": 1_200_000, "backend": "sbx", "ent_coef": "0.2", "train_freq": 2, "learning_starts": 10_000},
    "ant-dir-pearl": {"steps": 1_000_000},
    "hopper-param-pearl": {"steps": 300_000},
    "walker-param-pearl": {"steps": 300_000},
}

# Families whose shipped expert is distilled (`metadiffuser expert distill`) from one fine-tune per task
# of the conditioned expert (`expert train-tasks`, starting from an `expert train` run with DEFAULTS):
# what the per-task runs change. Hopper-Param: 30k env steps per task, 0.96 of the paper's Oracle per task
# against 0.48 for the conditioned expert (docs/results/experts.md#per-task-experts).
TASK_DEFAULTS: dict[str, dict] = {
    "hopper-param": {"steps": 30_000, "eval_every": 5_000, "learning_starts": 1_000},
}

# What `metadiffuser expert distill` changes per family (DistillConfig's fields).
DISTILL_DEFAULTS: dict[str, dict] = {}
