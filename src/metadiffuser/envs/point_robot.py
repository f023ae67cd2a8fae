"""Point-Robot (PEARL's point_robot.py, CORRO's PointRobot-v1).

A point in the plane moves by its action, rescaled from [-1, 1]^2 to [-0.1, 0.1]^2; the
reward after the move is the negative distance to the task's goal. The default variant
draws goals on the unit upper semicircle and starts at the origin; `square` draws goals and
starts uniformly on [-1, 1]^2 (PEARL's dense variant).
"""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np

from metadiffuser.envs.base import Task, TaskFamily

MAX_STEP = 0.1


def point_robot_reward(next_pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """r = -||s' - g||_2 along the last axis (works batched)."""
    return -np.linalg.norm(np.asarray(next_pos) - np.asarray(goal), axis=-1)


class PointRobotEnv(gym.Env):
    """One Point-Robot task. Never terminates; truncates after `episode_length` steps."""

    metadata = {"render_modes": []}

    def __init__(self, goal: Any = (1.0, 0.0), random_start: bool = False, episode_length: int = 20):
        self.goal = np.asarray(goal, dtype=np.float64).reshape(2)
        self.random_start = bool(random_start)
        self.episode_length = int(episode_length)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._pos = np.zeros(2)
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self.random_start:
            self._pos = self.np_random.uniform(-1.0, 1.0, size=2)
        else:
            self._pos = np.zeros(2)
        self._t = 0
        return self._pos.astype(np.float32), {"goal": self.goal.copy()}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        self._pos = self._pos + MAX_STEP * a
        self._t += 1
        reward = float(point_robot_reward(self._pos, self.goal))
        truncated = self._t >= self.episode_length
        return self._pos.astype(np.float32), reward, False, truncated, {"goal": self.goal.copy()}


class PointRobotFamily(TaskFamily):
    """40 Point-Robot goals from a fixed task seed; 30 train / 10 test."""

    obs_dim = 2
    act_dim = 2
    episode_length = 20
    suite = "toy"

    def __init__(self, variant: str = "semicircle", task_seed: int = 0, n_tasks: int = 40, n_test: int = 10):
        if variant not in ("semicircle", "square"):
            raise ValueError(f"unknown Point-Robot variant {variant!r}: choose 'semicircle' or 'square'")
        self.variant = variant
        self.name = "point-robot" if variant == "semicircle" else "point-robot-square"
        self.task_seed = task_seed
        self.n_tasks = n_tasks
        self.n_test = n_test

    def _sample_params(self, n: int, rng: np.random.Generator) -> np.ndarray:
        if self.variant == "semicircle":
            theta = rng.uniform(0.0, np.pi, size=n)
            return np.stack([np.cos(theta), np.sin(theta)], axis=1)
        return rng.uniform(-1.0, 1.0, size=(n, 2))

    def make_env(self, task: Task) -> gym.Env:
        return PointRobotEnv(goal=task.params, random_start=self.variant == "square", episode_length=self.episode_length)

    def expert_action(self, obs: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The analytic oracle: move straight at the goal as far as the action box allows."""
        return np.clip(self._desired(obs, params), -1.0, 1.0)

    def noisy_expert_action(self, obs: np.ndarray, params: np.ndarray, noise: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Noise on the desired (unclipped) step: a saturated action stays saturated, so the data
        keep the expert's speed far from the goal and vary near it (noise after the clip would
        slow every saturated step: mean return -4.27 instead of -4.09 at std 0.1)."""
        return np.clip(self._desired(obs, params) + noise, -1.0, 1.0)

    @staticmethod
    def _desired(obs: np.ndarray, params: np.ndarray) -> np.ndarray:
        return (np.asarray(params)[..., :2] - np.asarray(obs)) / MAX_STEP

    def snapshot_state(self, env: gym.Env):
        pr = cast(PointRobotEnv, env.unwrapped)
        return pr._pos.copy(), pr._t

    def restore_state(self, env: gym.Env, snapshot) -> np.ndarray:
        pr = cast(PointRobotEnv, env.unwrapped)
        pr._pos, pr._t = snapshot[0].copy(), snapshot[1]
        return pr._pos.astype(np.float32)

    def param_summary(self, params: np.ndarray) -> float:
        """The goal's angle."""
        return float(np.arctan2(params[1], params[0]))

    def describe(self) -> dict:
        return {**super().describe(), "variant": self.variant}
