"""Common machinery of the MuJoCo task families (Gymnasium v5 envs on the official bindings).

Each family wraps one Gymnasium env and replaces what the original benchmark defines
differently: the reward (computed here from the env's velocity and the clipped action, never
Gymnasium's own), the observation, the time step and, for the -Param families, the model's
physical parameters. The wrapper owns its simulator (one `gym.make` per env), so editing one
task's model never touches another's.
"""

from __future__ import annotations

import abc
import hashlib
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from metadiffuser.checkpoint import read_meta
from metadiffuser.envs.base import Task, TaskFamily
from metadiffuser.envs.shipped_experts import ROLES, load_shipped_actor, shipped_path

# A raw Gymnasium MuJoCo env (MujocoEnv: .model, .data, set_state, _get_obs, dt); the bindings
# ship no type information, so the hooks that reach into the simulator take it untyped.
SimEnv = Any


def require_mujoco() -> None:
    """A clear message instead of a deep import error when the optional extra is missing."""
    try:
        import mujoco  # noqa: F401
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError(
            "the MuJoCo task families need the `mujoco` extra: pip install -e \".[experts]\" "
            "(official mujoco bindings + stable-baselines3; no mujoco-py)"
        ) from e


class MujocoTaskEnv(gym.Wrapper):
    """One task of a MuJoCo family: the benchmark's reward and observation over a Gymnasium env.

    `set_params` switches the task in place (what expert training does each episode); the new
    parameters apply from the next `reset`.
    """

    def __init__(self, family: MujocoFamily, params: np.ndarray, **render_kwargs):
        require_mujoco()
        env = gym.make(family.gym_id, max_episode_steps=family.episode_length, disable_env_checker=True, **family.gym_kwargs, **render_kwargs)
        super().__init__(env)
        self.family = family
        family.prepare_model(self.unwrapped)
        self._base = family.snapshot_model(self.unwrapped)
        self.params = np.asarray(params, dtype=np.float64)
        self._pending = True
        low = np.full(family.obs_dim, -np.inf, np.float32)
        self.observation_space = gym.spaces.Box(low, -low, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (family.act_dim,), np.float32)

    def set_params(self, params: np.ndarray) -> None:
        self.params = np.asarray(params, dtype=np.float64)
        self._pending = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if self._pending:
            self.family.apply_params(self.unwrapped, self._base, self.params)
            self._pending = False
        obs, info = self.env.reset(seed=seed, options=options)
        return self.family.observation(obs, self.unwrapped), info

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(self.family.act_dim), -1.0, 1.0)
        obs, _, terminated, truncated, info = self.env.step(a)
        terminated = self.family.terminated(self.unwrapped, bool(terminated))
        reward = self.family.reward(info, a, self.params)
        return self.family.observation(obs, self.unwrapped), float(reward), bool(terminated), bool(truncated), info


class MujocoFamily(TaskFamily):
    """A task family on a Gymnasium MuJoCo env.

    Subclasses say which env (`gym_id`, `gym_kwargs`), how tasks are drawn (`_sample_params`),
    how a task enters the reward (`reward`) or the model (`apply_params`), and what the expert
    sees of a task (`expert_features`). The expert and medium policies are the family's shipped
    SAC actors (see `metadiffuser.experts`), loaded on first use.
    """

    gym_id: str
    gym_kwargs: dict[str, Any] = {}
    episode_length = 200
    learned_experts = True
    suite = "mujoco"

    def __init__(self, task_seed: int = 0, n_tasks: int = 40, n_test: int = 10):
        self.task_seed, self.n_tasks, self.n_test = task_seed, n_tasks, n_test
        self._actors: dict[str, Any] = {}
        self.experts_dir: Path | None = None  # None: the experts shipped with the package

    def use_experts_from(self, folder: Path) -> None:
        self.experts_dir = Path(folder)
        self._actors.clear()

    # ---- env construction
    def make_env(self, task: Task, **render_kwargs) -> MujocoTaskEnv:
        """`render_kwargs` (render_mode, width, height) go to gym.make, for videos."""
        return MujocoTaskEnv(self, task.params, **render_kwargs)

    def prepare_model(self, env: SimEnv) -> None:
        """Fix the model where the Gymnasium asset differs from the original (called once per env)."""

    def snapshot_model(self, env: SimEnv) -> dict[str, np.ndarray]:
        """The unrandomised values of what `apply_params` edits."""
        return {}

    def apply_params(self, env: SimEnv, base: dict[str, np.ndarray], params: np.ndarray) -> None:
        """Write a task's parameters into the simulator (reward-only families: nothing)."""

    def observation(self, obs: np.ndarray, env: SimEnv) -> np.ndarray:
        return np.asarray(obs, dtype=np.float32)

    def terminated(self, env: SimEnv, gym_terminated: bool) -> bool:
        """Whether the step ended the episode (default: Gymnasium's health check, as configured)."""
        return gym_terminated

    def snapshot_state(self, env: SimEnv):
        data = env.unwrapped.data
        return data.qpos.copy(), data.qvel.copy()

    def restore_state(self, env: SimEnv, snapshot) -> np.ndarray:
        raw = env.unwrapped
        raw.set_state(snapshot[0], snapshot[1])
        return self.observation(raw._get_obs(), raw)

    @abc.abstractmethod
    def reward(self, info: dict, action: np.ndarray, params: np.ndarray) -> float:
        """The benchmark's reward of one step (the action is already clipped to [-1, 1])."""

    @abc.abstractmethod
    def expert_features(self, params: np.ndarray) -> np.ndarray:
        """What the ground-truth-conditioned expert sees of a task, [..., F], roughly unit scale."""

    def context_features(self, params: np.ndarray) -> np.ndarray:
        return self.expert_features(params)

    @property
    def feature_dim(self) -> int:
        return int(np.shape(self.expert_features(self._sample_params(1, np.random.default_rng(0))[0]))[-1])

    # ---- the shipped experts
    def _actor(self, which: str):
        if which not in self._actors:
            self._actors[which] = load_shipped_actor(self.name, which, self.experts_dir)
        return self._actors[which]

    def _act(self, which: str, obs: np.ndarray, params: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        feats = np.broadcast_to(self.expert_features(np.asarray(params)), (*obs.shape[:-1], self.feature_dim))
        return self._actor(which).act(np.concatenate([obs, feats.astype(np.float32)], axis=-1))

    def expert_info(self) -> dict:
        """The shipped experts' metadata (training step and evaluation return of each role)."""
        paths = {role: shipped_path(self.name, role, self.experts_dir) for role in ROLES}
        return {role: read_meta(p) for role, p in paths.items() if p.exists()}

    def expert_action(self, obs: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The Oracle: the SAC expert's deterministic action given the true task parameters."""
        return self._act("expert", obs, params)

    def medium_action(self, obs: np.ndarray, params: np.ndarray) -> np.ndarray:
        """An earlier policy of the expert's training (a snapshot; for a distilled expert, the conditioned
        expert it started from), at about half the expert's return."""
        return self._act("medium", obs, params)

    def expert_digests(self) -> dict[str, str]:
        """A content hash of each expert policy the family acts with: data collected with other
        weights (a newly shipped expert, another `experts_dir`) are never taken for these."""
        paths = {role: shipped_path(self.name, role, self.experts_dir) for role in ROLES}
        return {role: hashlib.sha256(p.read_bytes()).hexdigest()[:16] for role, p in paths.items() if p.exists()}

    def describe(self) -> dict:
        gym = {"gym_id": self.gym_id, "gym_kwargs": {k: v for k, v in self.gym_kwargs.items()}}
        return {**super().describe(), **gym, "experts": self.expert_digests()}


def log_uniform_multipliers(rng: np.random.Generator, n: int, size: int, limit: float = 3.0) -> np.ndarray:
    """Exponents u ~ U(-limit, limit), one per randomised element (rand_param_envs' scheme)."""
    return rng.uniform(-limit, limit, size=(n, size))
