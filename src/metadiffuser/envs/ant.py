"""Ant-Dir on Ant-v5: CORRO's variant (the paper's, `ant-dir`) and PEARL's (`ant-dir-pearl`).

Both: directions theta ~ U[0, 2 pi), dt 0.05 (0.01 x 5), gear 150, 27-D observation qpos[2:] + qvel
without contact forces, reset qpos + U(-0.1, 0.1), qvel + 0.1 N(0, 1); 200 steps. The velocity is
the torso body frame's xy displacement over dt (CORRO's `get_body_com("torso")`).

    ant-dir (CORRO ant_dir.py, the paper's data):  r = v_xy . (cos theta, sin theta); never terminates
    ant-dir-pearl (PEARL ant_dir.py):               r = v_xy . dir - 0.5 ||a||^2 - c * contact + 1,
                                                    terminates when not finite or torso z leaves [0.2, 1]

The PEARL original ran on MuJoCo 2.0, where cfrc_ext read as zero, so its data had no contact
cost; `contact_cost_weight = 0` mimics that (PEARL's formula has c = 5e-4).
"""

from __future__ import annotations

import numpy as np

from metadiffuser.envs.mujoco_base import MujocoFamily

CTRL_COST = 0.5


def direction_progress(velocity_xy, theta) -> np.ndarray:
    """The torso's velocity along the task's direction: CORRO's whole reward."""
    direction = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    return np.sum(np.asarray(velocity_xy) * direction, axis=-1)


def ant_dir_reward(velocity_xy, action, theta, contact_cost: float = 0.0) -> np.ndarray:
    """PEARL's reward (the `-pearl` variant)."""
    return direction_progress(velocity_xy, theta) - CTRL_COST * np.sum(np.square(action), axis=-1) - contact_cost + 1.0


class AntDirFamily(MujocoFamily):
    """CORRO's Ant-Dir, the paper's: directional progress only, no termination; 40 tasks, 30 / 10."""

    name = "ant-dir"
    variant = "corro"
    gym_id = "Ant-v5"
    gym_kwargs = {
        "include_cfrc_ext_in_observation": False,
        "contact_cost_weight": 0.0,
        "ctrl_cost_weight": 0.0,
        "healthy_reward": 0.0,
        "terminate_when_unhealthy": False,
        "reset_noise_scale": 0.1,
    }
    obs_dim = 27
    act_dim = 8

    def _sample_params(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(0.0, 2 * np.pi, size=(n, 1))

    def _velocity(self, info: dict) -> np.ndarray:
        return np.array([info["x_velocity"], info["y_velocity"]])

    def reward(self, info: dict, action: np.ndarray, params: np.ndarray) -> float:
        return float(direction_progress(self._velocity(info), params[0]))

    def expert_features(self, params: np.ndarray) -> np.ndarray:
        theta = np.asarray(params, dtype=np.float64)[..., 0]
        return np.stack([np.cos(theta), np.sin(theta)], axis=-1)


class AntDirPearlFamily(AntDirFamily):
    """PEARL's Ant-Dir: survival bonus, control cost, termination outside z in [0.2, 1]."""

    name = "ant-dir-pearl"
    variant = "pearl"
    gym_kwargs = {
        "include_cfrc_ext_in_observation": False,
        "contact_cost_weight": 0.0,
        "ctrl_cost_weight": CTRL_COST,
        "healthy_z_range": (0.2, 1.0),
        "terminate_when_unhealthy": True,
        "reset_noise_scale": 0.1,
    }

    def reward(self, info: dict, action: np.ndarray, params: np.ndarray) -> float:
        return float(ant_dir_reward(self._velocity(info), action, params[0]))
