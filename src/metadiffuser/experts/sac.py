"""Train one ground-truth-conditioned SAC expert per family (SBX or stable-baselines3), resumably.

The paper trains a SAC expert per task; that costs far more than a 2-core machine has, so one
policy is trained per family instead, on observation + the task's true parameters
(`family.expert_features`), with a fresh task drawn from the family's distribution every
episode. It is the Oracle of the results and the source of the expert data; an earlier
snapshot of the same training at about half its return gives the medium data.

    <out>/expert_config.json         the ExpertConfig (a resume must match it)
    <out>/train_state.safetensors    SAC weights, optimiser states and replay buffer (+ .json)
    <out>/snapshots/step_<n>.safetensors   the actor at each evaluation
    <out>/progress.jsonl             evaluation returns, one JSON line per evaluation
    <out>/tb/                        TensorBoard logs

Nothing is pickled: the training state is tensors in safetensors plus JSON, so an interrupted
run continues from its last checkpoint (the env restarts a fresh episode there).

Backends: `sbx` (JAX, `pip install sbx-rl`) ran the same SAC 1.3x as fast on one CPU core as
`sb3` here (bench/experts/sac_speed.py: 187 vs 142 env steps/s on Hopper-Param); both share SB3's replay buffer and learn loop, and both
export the same plain torch actor, so shipped experts load without either library.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from metadiffuser.checkpoint import atomic_write_text
from metadiffuser.data.collect import rollout
from metadiffuser.data.policies import ExpertPolicy
from metadiffuser.envs import get_family
from metadiffuser.envs.base import Task
from metadiffuser.envs.mujoco_base import MujocoFamily
from metadiffuser.envs.shipped_experts import SquashedGaussianActor, save_actor
from metadiffuser.experts.config import DEFAULTS, TASK_DEFAULTS, TASK_POOLS, ExpertConfig, config_identity, sac_ent_coef
from metadiffuser.experts.train_state import backend, load_learner_state, load_train_state, save_train_state
from metadiffuser.experts.training_log import record_process
from metadiffuser.resume import StopRequest
from metadiffuser.runtime import Log, resolve_device, tb_writer


def snapshot_path(run: Path, step: int) -> Path:
    """Where a training run keeps the actor it evaluated at env step `step` (export, distil and the
    bench scripts read them back by step)."""
    return Path(run) / "snapshots" / f"step_{step:08d}.safetensors"


def mujoco_family(env: str) -> MujocoFamily:
    """The family of `env`, which must have learned (SAC) experts."""
    family = get_family(env)
    if not isinstance(family, MujocoFamily):
        raise ValueError(f"{env} has an analytic or scripted expert; SAC experts are for the MuJoCo families")
    return family


def evaluation_due(prev: int, n: int, every: int, total: int) -> bool:
    """Whether the rollout that ran steps prev+1..n passed a multiple of `every` (or the end):
    rollouts of `train_freq` > 1 steps, or a run resumed at an odd step, end at steps that
    never are one."""
    return n // every > prev // every or (n >= total > prev)


def default_expert_config(env: str) -> ExpertConfig:
    mujoco_family(env)
    return ExpertConfig(env=env, **DEFAULTS.get(env, {"steps": 300_000}))


def default_task_config(env: str, init_from: str = "") -> ExpertConfig:
    """The per-task fine-tune of `env`'s recipe (TASK_DEFAULTS over DEFAULTS), starting from the
    conditioned run `init_from` (`task` is set per run by `expert train-tasks`)."""
    return dataclasses.replace(default_expert_config(env), **TASK_DEFAULTS.get(env, {}), init_from=init_from)


class TaskSamplingEnv(gym.Env):
    """A family env whose task is redrawn every episode (from the distribution, or from the family's
    own tasks: `task_pool`); the observation carries the task's ground-truth features, so one policy
    can act well in all of them."""

    def __init__(self, family: MujocoFamily, seed: int, shaping: str = "", task_pool: str = "sampled", task: int = -1):
        if task_pool not in TASK_POOLS:
            raise ValueError(f"unknown task_pool {task_pool!r}; choose from {TASK_POOLS}")
        self.family, self.shaping = family, shaping
        self.pool = np.stack([t.params for t in family.all_tasks()]) if task_pool == "family" else None
        if task >= 0:  # a per-task expert: the pool is that one task
            self.pool = own_task(family, task).params[None]
        self.rng = np.random.default_rng(seed)
        first = self._draw()
        self.env = family.make_env(Task(family.name, 0, first))
        self.params = first
        dim = family.obs_dim + family.feature_dim
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (family.act_dim,), np.float32)
        self._seed = seed

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, self.family.expert_features(self.params)]).astype(np.float32)

    def _draw(self) -> np.ndarray:
        if self.pool is None:
            return self.family._sample_params(1, self.rng)[0]
        return self.pool[int(self.rng.integers(len(self.pool)))]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.params = self._draw()
        self.env.set_params(self.params)
        obs, info = self.env.reset(seed=int(self.rng.integers(2**31)))
        return self._obs(obs), info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        if self.shaping == "healthy":
            healthy = bool(self.env.unwrapped.is_healthy)
            r, term = r + float(healthy), term or not healthy
        return self._obs(obs), r, term, trunc, info


def own_task(family: MujocoFamily, index: int) -> Task:
    """The family's task with this Task.index (a per-task expert's task)."""
    tasks = family.all_tasks()
    if not 0 <= index < len(tasks):
        raise ValueError(f"task {index}: {family.name} has tasks 0..{len(tasks) - 1}")
    return tasks[index]


def expert_policy(family: MujocoFamily, actor: SquashedGaussianActor) -> ExpertPolicy:
    def act(obs: np.ndarray, params: np.ndarray) -> np.ndarray:
        feats = np.broadcast_to(family.expert_features(params), (*np.shape(obs)[:-1], family.feature_dim))
        return actor.act(np.concatenate([obs, feats], axis=-1))

    return ExpertPolicy(act)


def evaluation_tasks(family: MujocoFamily) -> tuple[list[Task], int]:
    """The family's test tasks, with enough episodes each for about 10 evaluation episodes."""
    tasks = family.test_tasks()
    return tasks, max(1, math.ceil(10 / len(tasks)))


def evaluate_policy(family: MujocoFamily, policy, seed: int = 777, task: int = -1) -> float:
    """Mean return on the test tasks (about 10 episodes); with `task` >= 0, 3 episodes of that task."""
    tasks, n = ([own_task(family, task)], 3) if task >= 0 else evaluation_tasks(family)
    return float(np.mean([ep.episode_return for k, t in enumerate(tasks) for ep in rollout(family, t, policy, n, seed + 100 * k)]))


def actor_snapshot(model, family: MujocoFamily, cfg: ExpertConfig) -> SquashedGaussianActor:
    return backend(cfg.backend).actor(model, family.obs_dim + family.feature_dim, family.act_dim, cfg.hidden).eval()


def make_model(cfg: ExpertConfig, env: gym.Env, device: str | torch.device):
    """A fresh learner of the configured backend and algo (SAC: the same hyperparameters in both backends)."""
    kwargs: dict[str, Any] = dict(
        learning_rate=cfg.lr,
        buffer_size=max(cfg.steps, 1),
        learning_starts=cfg.learning_starts,
        batch_size=cfg.batch_size,
        tau=cfg.tau,
        gamma=cfg.gamma,
        ent_coef=sac_ent_coef(cfg.ent_coef),
        train_freq=cfg.train_freq,
        gradient_steps=cfg.gradient_steps,
        policy_kwargs=policy_kwargs(cfg),
        seed=cfg.seed,
        verbose=0,
    )
    if cfg.algo == "crossq":
        del kwargs["tau"]  # no target network
    return backend(cfg.backend).make(env, device, cfg.threads, algo=cfg.algo, **kwargs)


def policy_kwargs(cfg: ExpertConfig) -> dict[str, Any]:
    """The network settings of the configured learner; plain SAC keeps the one list it always had."""
    arch: list[int] | dict[str, list[int]] = list(cfg.hidden)
    if cfg.critic_hidden:
        arch = {"pi": list(cfg.hidden), "qf": list(cfg.critic_hidden)}
    out: dict[str, Any] = {"net_arch": arch}
    if cfg.layer_norm:
        out["layer_norm"] = True
    if cfg.dropout:
        out["dropout_rate"] = cfg.dropout
    if cfg.algo == "crossq":
        out["renorm_warmup_steps"] = cfg.renorm_warmup
    return out


def train_expert(cfg: ExpertConfig, out: Path, log: Log = print, progress: bool = True) -> Path:
    """Train (or resume) the family's SAC expert in `out`; returns `out`."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    family = mujoco_family(cfg.env)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "expert_config.json"
    if cfg_path.exists() and config_identity(json.loads(cfg_path.read_text())) != cfg.identity():
        raise ValueError(f"{out} holds an expert run with another config ({cfg_path}); use another --out")
    atomic_write_text(cfg_path, json.dumps(cfg.to_json(), indent=2))
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    model = make_model(cfg, TaskSamplingEnv(family, cfg.seed, cfg.train_shaping, cfg.task_pool, cfg.task), device)
    state_path = out / "train_state.safetensors"
    start = load_train_state(state_path, model, cfg) if state_path.exists() else 0
    if not start and cfg.init_from:
        load_learner_state(Path(cfg.init_from), model, cfg)
        log(f"[expert] starting from the learner state of {cfg.init_from}")
    if start >= cfg.steps:
        log(f"[expert] {out} already trained for {start} steps")
        return out
    if start:
        log(f"[expert] resuming {cfg.env} at step {start}")
    record_process(out, start)
    writer = tb_writer(out / "tb")
    progress_file = out / "progress.jsonl"
    bar = tqdm(total=cfg.steps, initial=start, desc=f"{cfg.algo.upper()} {cfg.env}", disable=not progress, mininterval=2.0)
    t0 = time.time()

    class Monitor(BaseCallback):
        """Progress every step; evaluation and checkpoint at rollout end, when the step's
        transition is already in the replay buffer (SB3 stores it after `_on_step`)."""

        def __init__(self) -> None:
            super().__init__()
            self.last = start  # the step of the previous rollout end

        def _on_step(self) -> bool:
            bar.update(1)
            return not stop.requested  # False ends model.learn after this step

        def _on_rollout_end(self) -> None:
            n, prev = self.model.num_timesteps, self.last
            self.last = n
            if evaluation_due(prev, n, cfg.eval_every, cfg.steps):
                actor = actor_snapshot(self.model, family, cfg)
                ret = evaluate_policy(family, expert_policy(family, actor), task=cfg.task)
                save_actor(snapshot_path(out, n), actor, {"family": cfg.env, "step": n, "eval_return": ret})
                save_train_state(state_path, self.model, cfg)
                rec = {"step": n, "eval_return": ret, "seconds": time.time() - t0}
                with progress_file.open("a") as f:
                    f.write(json.dumps(rec) + "\n")
                writer.add_scalar("expert/eval_return", ret, n)
                bar.set_postfix(ret=f"{ret:.1f}")
                log(f"[expert] {cfg.env} step {n}: eval return {ret:.2f} ({(n - start) / (time.time() - t0):.0f} steps/s)")

    try:
        with StopRequest() as stop:
            model.learn(total_timesteps=cfg.steps - start, callback=Monitor(), reset_num_timesteps=False)
        if stop.requested:
            save_train_state(state_path, model, cfg)
            log(f"[expert] stopped at step {model.num_timesteps}; saved, rerun the same command to resume")
            raise KeyboardInterrupt
    finally:
        bar.close()
        writer.close()
    log(f"[expert] {cfg.env} trained to step {model.num_timesteps}; `metadiffuser expert export --env {cfg.env} --out {out}` ships its best snapshot")
    return out
