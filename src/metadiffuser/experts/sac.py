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

Backends: `sbx` (JAX, `pip install sbx-rl`) runs the same SAC about twice as fast on one CPU
core as `sb3` (bench/sac_speed.py); both share SB3's replay buffer and learn loop, and both
export the same plain torch actor, so shipped experts load without either library.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from metadiffuser.checkpoint import atomic_write_text, load_checkpoint, save_checkpoint
from metadiffuser.data.collect import rollout
from metadiffuser.data.policies import ExpertPolicy, RandomPolicy
from metadiffuser.envs import get_family
from metadiffuser.envs.base import Task
from metadiffuser.envs.mujoco_base import MujocoFamily
from metadiffuser.experts.actor import SquashedGaussianActor, load_actor, save_actor
from metadiffuser.experts.store import WEIGHTS_DIR, shipped_path
from metadiffuser.resume import StopRequest, load_optimizer, optimizer_tensors
from metadiffuser.runtime import resolve_device, tb_writer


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

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown SAC backend {self.backend!r}; choose from {BACKENDS}")

    def identity(self) -> dict:
        """What a resumed run must share with the run it continues (it may train longer)."""
        return config_identity(self.to_json())


RESUMABLE_KEYS = ("steps", "eval_every", "threads", "device")
BACKENDS = ("sb3", "sbx")


def config_identity(d: dict) -> dict:
    """The identity of a stored config dict; configs written before backends existed were SB3's."""
    return {k: v for k, v in json.loads(json.dumps({"backend": "sb3", **d})).items() if k not in RESUMABLE_KEYS}


def read_expert_config(out: Path) -> ExpertConfig:
    d = json.loads((Path(out) / "expert_config.json").read_text())
    return ExpertConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


# What each family's expert needs within this machine's budget (SAC ~55-65 steps/s per core).
# The shipped experts are the best evaluated snapshots of runs this long (Ant-Dir walks only after ~600k).
# The CORRO variants (the paper's Ant-Dir, Hopper-Param, Walker-Param) train with SBX.
DEFAULTS: dict[str, dict] = {
    "cheetah-vel": {"steps": 400_000},
    "cheetah-dir": {"steps": 400_000},
    "ant-dir": {"steps": 1_000_000, "backend": "sbx"},
    "hopper-param": {"steps": 600_000, "backend": "sbx"},
    "walker-param": {"steps": 1_000_000, "backend": "sbx"},
    "ant-dir-pearl": {"steps": 1_000_000},
    "hopper-param-pearl": {"steps": 300_000},
    "walker-param-pearl": {"steps": 300_000},
}


def default_expert_config(env: str) -> ExpertConfig:
    family = get_family(env)
    if not isinstance(family, MujocoFamily):
        raise ValueError(f"{env} has an analytic expert; SAC experts are for the MuJoCo families")
    return ExpertConfig(env=env, **DEFAULTS.get(env, {"steps": 300_000}))


class TaskSamplingEnv(gym.Env):
    """A family env whose task is redrawn every episode; the observation carries the task's
    ground-truth features, so one policy can act well in all of them."""

    def __init__(self, family: MujocoFamily, seed: int):
        self.family = family
        self.rng = np.random.default_rng(seed)
        first = family._sample_params(1, self.rng)[0]
        self.env = family.make_env(Task(family.name, 0, first))
        self.params = first
        dim = family.obs_dim + family.feature_dim
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (family.act_dim,), np.float32)
        self._seed = seed

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, self.family.expert_features(self.params)]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.params = self.family._sample_params(1, self.rng)[0]
        self.env.set_params(self.params)
        obs, info = self.env.reset(seed=int(self.rng.integers(2**31)))
        return self._obs(obs), info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        return self._obs(obs), r, term, trunc, info


def expert_policy(family: MujocoFamily, actor: SquashedGaussianActor) -> ExpertPolicy:
    def act(obs: np.ndarray, params: np.ndarray) -> np.ndarray:
        feats = np.broadcast_to(family.expert_features(params), (*np.shape(obs)[:-1], family.feature_dim))
        return actor.act(np.concatenate([obs, feats], axis=-1))

    return ExpertPolicy(act)


def evaluation_tasks(family: MujocoFamily) -> tuple[list[Task], int]:
    """The family's test tasks, with enough episodes each for about 10 evaluation episodes."""
    tasks = family.test_tasks()
    return tasks, max(1, math.ceil(10 / len(tasks)))


def evaluate_policy(family: MujocoFamily, policy, seed: int = 777) -> float:
    tasks, n = evaluation_tasks(family)
    return float(np.mean([ep.episode_return for k, t in enumerate(tasks) for ep in rollout(family, t, policy, n, seed + 100 * k)]))


# --------------------------------------------------------------------------- training state
def _sb3_tensors(model) -> tuple[dict[str, torch.Tensor], dict]:
    tensors = {f"policy.{k}": v for k, v in model.policy.state_dict().items()}
    groups = {}
    for name, opt in (("actor_opt", model.actor.optimizer), ("critic_opt", model.critic.optimizer), ("ent_opt", model.ent_coef_optimizer)):
        t, g = optimizer_tensors(name, opt)
        tensors.update(t)
        groups[name] = g
    tensors["log_ent_coef"] = model.log_ent_coef.detach()
    return tensors, groups


def _load_sb3_tensors(model, tensors: dict[str, torch.Tensor], groups: dict) -> None:
    model.policy.load_state_dict({k[7:]: v for k, v in tensors.items() if k.startswith("policy.")})
    load_optimizer("actor_opt", model.actor.optimizer, tensors, groups["actor_opt"])
    load_optimizer("critic_opt", model.critic.optimizer, tensors, groups["critic_opt"])
    load_optimizer("ent_opt", model.ent_coef_optimizer, tensors, groups["ent_opt"])
    with torch.no_grad():
        model.log_ent_coef.copy_(tensors["log_ent_coef"])


def save_train_state(path: Path, model, cfg: ExpertConfig) -> None:
    if cfg.backend == "sbx":
        from metadiffuser.experts.sbx_backend import state_tensors

        tensors, groups = state_tensors(model), {}
    else:
        tensors, groups = _sb3_tensors(model)
    rb = model.replay_buffer
    n = rb.buffer_size if rb.full else rb.pos
    for f in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        tensors[f"replay.{f}"] = torch.from_numpy(np.ascontiguousarray(getattr(rb, f)[:n]))
    meta = {
        "kind": "sac-train-state",
        "config": cfg.to_json(),
        "num_timesteps": int(model.num_timesteps),
        "n_updates": int(model._n_updates),
        "episode_num": int(model._episode_num),
        "replay_pos": int(rb.pos),
        "replay_full": bool(rb.full),
        "param_groups": groups,
    }
    save_checkpoint(path, tensors, meta)


def load_train_state(path: Path, model, cfg: ExpertConfig) -> int:
    tensors, meta = load_checkpoint(path, "sac-train-state")
    if config_identity(meta["config"]) != cfg.identity():
        raise ValueError(f"{path} was written by another expert config; use another --out or the same settings")
    if cfg.backend == "sbx":
        from metadiffuser.experts.sbx_backend import load_state_tensors

        load_state_tensors(model, tensors)
    else:
        _load_sb3_tensors(model, tensors, meta["param_groups"])
    rb = model.replay_buffer
    for f in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        arr = tensors[f"replay.{f}"].numpy()
        getattr(rb, f)[: len(arr)] = arr
    rb.pos, rb.full = meta["replay_pos"], meta["replay_full"]
    model.num_timesteps = meta["num_timesteps"]
    model._n_updates = meta["n_updates"]
    model._episode_num = meta["episode_num"]
    return model.num_timesteps


def _snapshot(model, family: MujocoFamily, cfg: ExpertConfig) -> SquashedGaussianActor:
    dims = (family.obs_dim + family.feature_dim, family.act_dim, cfg.hidden)
    if cfg.backend == "sbx":
        from metadiffuser.experts.sbx_backend import actor_from_sbx

        return actor_from_sbx(model, *dims).eval()
    return SquashedGaussianActor.from_sb3(model.actor, *dims).eval()


def make_model(cfg: ExpertConfig, env: gym.Env, device: str):
    """A fresh SAC of the configured backend (same hyperparameters for both)."""
    kwargs = dict(
        learning_rate=cfg.lr,
        buffer_size=max(cfg.steps, 1),
        learning_starts=cfg.learning_starts,
        batch_size=cfg.batch_size,
        tau=cfg.tau,
        gamma=cfg.gamma,
        policy_kwargs={"net_arch": list(cfg.hidden)},
        seed=cfg.seed,
        verbose=0,
    )
    if cfg.backend == "sbx":
        from metadiffuser.experts.sbx_backend import limit_threads

        limit_threads(cfg.threads)
        try:
            from sbx import SAC
        except ImportError as e:
            raise ImportError("the sbx backend needs `pip install sbx-rl` (or choose --backend sb3)") from e
        return SAC("MlpPolicy", env, **kwargs)
    from stable_baselines3 import SAC as SB3SAC

    return SB3SAC("MlpPolicy", env, device=device, **kwargs)


def train_expert(cfg: ExpertConfig, out: Path, log=print, progress: bool = True) -> Path:
    """Train (or resume) the family's SAC expert in `out`; returns `out`."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    family = get_family(cfg.env)
    if not isinstance(family, MujocoFamily):
        raise ValueError(f"{cfg.env} has an analytic expert; SAC experts are for the MuJoCo families")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "expert_config.json"
    if cfg_path.exists() and config_identity(json.loads(cfg_path.read_text())) != cfg.identity():
        raise ValueError(f"{out} holds an expert run with another config ({cfg_path}); use another --out")
    atomic_write_text(cfg_path, json.dumps(cfg.to_json(), indent=2))
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    model = make_model(cfg, TaskSamplingEnv(family, cfg.seed), device)
    state_path = out / "train_state.safetensors"
    start = load_train_state(state_path, model, cfg) if state_path.exists() else 0
    if start >= cfg.steps:
        log(f"[expert] {out} already trained for {start} steps")
        return out
    if start:
        log(f"[expert] resuming {cfg.env} at step {start}")
    writer = tb_writer(out / "tb")
    progress_file = out / "progress.jsonl"
    bar = tqdm(total=cfg.steps, initial=start, desc=f"SAC {cfg.env}", disable=not progress, mininterval=2.0)
    t0 = time.time()

    class Monitor(BaseCallback):
        """Progress every step; evaluation and checkpoint at rollout end, when the step's
        transition is already in the replay buffer (SB3 stores it after `_on_step`)."""

        def _on_step(self) -> bool:
            bar.update(1)
            return not stop.requested  # False ends model.learn after this step

        def _on_rollout_end(self) -> None:
            n = self.model.num_timesteps
            if n % cfg.eval_every == 0 or n == cfg.steps:
                actor = _snapshot(self.model, family, cfg)
                ret = evaluate_policy(family, expert_policy(family, actor))
                save_actor(out / "snapshots" / f"step_{n:08d}.safetensors", actor, {"family": cfg.env, "step": n, "eval_return": ret})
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
    return out


# --------------------------------------------------------------------------- export
def read_progress(out: Path) -> list[dict]:
    path = Path(out) / "progress.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"no progress.jsonl in {out}: train the expert first (`metadiffuser expert train`)")
    recs = {}
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    for i, line in enumerate(lines):
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:  # a kill during the append: the last line may be cut short
                break
            raise ValueError(f"{path}: line {i + 1} is not JSON") from None
        recs[r["step"]] = r  # a resumed run may repeat a step; the last line wins
    return [recs[k] for k in sorted(recs)]


def choose_snapshots(records: list[dict], random_return: float, target: float = 0.5, score=None, rerank: int = 3) -> tuple[dict, dict]:
    """The expert is the best evaluated snapshot; the medium one is the earlier snapshot whose
    return is nearest `target` of the way from the random to the expert return.

    Each training-time evaluation is a handful of episodes, so the single best one is often a
    lucky draw; with `score(record) -> return` (a longer evaluation), the `rerank` best
    snapshots are evaluated again and the best of those re-scored returns wins."""
    if not records:
        raise ValueError("no evaluated snapshots to choose from")
    ranked = sorted(records, key=lambda r: (r["eval_return"], r["step"]), reverse=True)
    if score is None:
        best = ranked[0]
        best_return = best["eval_return"]
    else:
        rescored = [{**r, "rescored_return": float(score(r))} for r in ranked[: max(rerank, 1)]]
        best = max(rescored, key=lambda r: (r["rescored_return"], r["step"]))
        best_return = best["rescored_return"]
    goal = random_return + target * (best_return - random_return)
    earlier = [r for r in records if r["step"] < best["step"]] or [best]
    medium = min(earlier, key=lambda r: abs(r["eval_return"] - goal))
    return best, {**medium, "target_return": goal}


RERANK_SEED = 4242  # the re-scoring episodes differ from the training-time evaluations (seed 777)


def export_expert(out: Path, dest: Path | None = None, target: float = 0.5, log=print, rerank: int = 3) -> dict:
    """Copy the chosen expert and medium snapshots of a training run to the shipped weights
    (the expert: the best of the `rerank` best-evaluated snapshots, evaluated again; 0: no re-scoring)."""
    out = Path(out)
    cfg = read_expert_config(out)
    family = get_family(cfg.env)
    random_return = evaluate_policy(family, RandomPolicy(family.act_dim))

    def score(rec: dict) -> float:  # 3x the episodes of a training-time evaluation, other seeds
        actor, _ = load_actor(out / "snapshots" / f"step_{rec['step']:08d}.safetensors", cfg.env)
        policy = expert_policy(family, actor)
        return float(np.mean([evaluate_policy(family, policy, seed=RERANK_SEED + 1000 * i) for i in range(3)]))

    best, medium = choose_snapshots(read_progress(out), random_return, target, score if rerank > 0 else None, rerank)
    summary = {"env": cfg.env, "random_return": random_return, "expert_config": cfg.to_json()}
    for role, rec in (("expert", best), ("medium", medium)):
        actor, meta = load_actor(out / "snapshots" / f"step_{rec['step']:08d}.safetensors", cfg.env)
        path = shipped_path(cfg.env, role, dest or WEIGHTS_DIR)
        info = {"family": cfg.env, "role": role, "step": rec["step"], "eval_return": rec["eval_return"], "random_return": random_return}
        if "rescored_return" in rec:
            info["rescored_return"] = rec["rescored_return"]
        save_actor(path, actor, {**info, "expert_config": cfg.to_json()})
        summary[role] = info
        log(f"[expert] {cfg.env} {role}: snapshot at step {rec['step']} (eval return {rec['eval_return']:.2f}) -> {path}")
    return summary
