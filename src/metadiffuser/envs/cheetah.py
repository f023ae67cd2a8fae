"""Cheetah-Vel and Cheetah-Dir (PEARL's half_cheetah_vel.py / half_cheetah_dir.py) on HalfCheetah-v5.

dt = 0.01 x 5 = 0.05, reset noise qpos + U(-0.1, 0.1), qvel + 0.1 N(0, 1) (Gymnasium's defaults
match). The observation is the original 20-D one: Gymnasium's 17-D qpos[1:] + qvel plus the
torso's body position (3, absolute x included). Never terminates; 200 steps.

    Cheetah-Vel: r = -|v - v_goal| - 0.05 ||a||^2,  v_goal ~ U[0, 3]
    Cheetah-Dir: r = d * v - 0.05 ||a||^2,          d in {+1, -1}
"""

from __future__ import annotations

import numpy as np

from metadiffuser.envs.base import Task
from metadiffuser.envs.mujoco_base import MujocoFamily, SimEnv

CTRL_COST = 0.05


def cheetah_vel_reward(velocity, action, goal_velocity) -> np.ndarray:
    return -np.abs(np.asarray(velocity) - goal_velocity) - CTRL_COST * np.sum(np.square(action), axis=-1)


def cheetah_dir_reward(velocity, action, direction) -> np.ndarray:
    return direction * np.asarray(velocity) - CTRL_COST * np.sum(np.square(action), axis=-1)


class _CheetahFamily(MujocoFamily):
    gym_id = "HalfCheetah-v5"
    gym_kwargs = {"reset_noise_scale": 0.1, "ctrl_cost_weight": CTRL_COST}
    obs_dim = 20
    act_dim = 6

    def observation(self, obs: np.ndarray, env: SimEnv) -> np.ndarray:
        return np.concatenate([obs, env.data.body("torso").xpos]).astype(np.float32)


class CheetahVelFamily(_CheetahFamily):
    """Goal velocities v_goal ~ U[0, 3]; 40 tasks, 30 train / 10 test."""

    name = "cheetah-vel"

    def _sample_params(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(0.0, 3.0, size=(n, 1))

    def reward(self, info: dict, action: np.ndarray, params: np.ndarray) -> float:
        return float(cheetah_vel_reward(info["x_velocity"], action, params[0]))

    def expert_features(self, params: np.ndarray) -> np.ndarray:
        return np.asarray(params, dtype=np.float64)[..., :1] / 1.5 - 1.0


class CheetahDirFamily(_CheetahFamily):
    """Two tasks, forward (d = +1) and backward (d = -1); train = test, as in the paper."""

    name = "cheetah-dir"

    def __init__(self, task_seed: int = 0):
        super().__init__(task_seed=task_seed, n_tasks=2, n_test=2)

    def _sample_params(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.choice([1.0, -1.0], size=(n, 1))

    def all_tasks(self) -> list[Task]:
        return [Task(self.name, 0, np.array([1.0])), Task(self.name, 1, np.array([-1.0]))]

    def _split(self) -> tuple[list[Task], list[Task]]:
        tasks = self.all_tasks()
        return tasks, tasks

    def reward(self, info: dict, action: np.ndarray, params: np.ndarray) -> float:
        return float(cheetah_dir_reward(info["x_velocity"], action, params[0]))

    def expert_features(self, params: np.ndarray) -> np.ndarray:
        return np.asarray(params, dtype=np.float64)[..., :1]
