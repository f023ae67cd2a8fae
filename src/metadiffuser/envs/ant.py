"""Ant-Dir (PEARL's ant_dir.py) on Ant-v5.

dt 0.05 (0.01 x 5), gear 150, 27-D observation qpos[2:] + qvel without contact forces,
terminates when the state is not finite or the torso height leaves [0.2, 1.0]; 200 steps.

    r = v_xy . (cos theta, sin theta) - 0.5 ||a||^2 - c * sum(clip(cfrc_ext, -1, 1)^2) + 1

The original ran on MuJoCo 2.0, where cfrc_ext read as zero, so its data had no contact cost;
`contact_cost_weight = 0` here mimics that (PEARL's formula has c = 5e-4).
"""

from __future__ import annotations

import numpy as np

from metadiffuser.envs.mujoco_base import MujocoFamily

CTRL_COST = 0.5


def ant_dir_reward(velocity_xy, action, theta, contact_cost: float = 0.0) -> np.ndarray:
    direction = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    forward = np.sum(np.asarray(velocity_xy) * direction, axis=-1)
    return forward - CTRL_COST * np.sum(np.square(action), axis=-1) - contact_cost + 1.0


class AntDirFamily(MujocoFamily):
    """Directions theta ~ U[0, 2 pi); 40 tasks, 30 train / 10 test."""

    name = "ant-dir"
    gym_id = "Ant-v5"
    gym_kwargs = {
        "include_cfrc_ext_in_observation": False,
        "contact_cost_weight": 0.0,
        "ctrl_cost_weight": CTRL_COST,
        "healthy_z_range": (0.2, 1.0),
        "terminate_when_unhealthy": True,
        "reset_noise_scale": 0.1,
    }
    obs_dim = 27
    act_dim = 8

    def _sample_params(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(0.0, 2 * np.pi, size=(n, 1))

    def reward(self, info: dict, action: np.ndarray, params: np.ndarray) -> float:
        v = np.array([info["x_velocity"], info["y_velocity"]])
        return float(ant_dir_reward(v, action, params[0]))

    def expert_features(self, params: np.ndarray) -> np.ndarray:
        theta = np.asarray(params, dtype=np.float64)[..., 0]
        return np.stack([np.cos(theta), np.sin(theta)], axis=-1)
