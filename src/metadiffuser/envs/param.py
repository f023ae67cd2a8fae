"""Hopper-Param and Walker-Param (rand_param_envs' hopper_rand_params / walker2d_rand_params).

Every element of body_mass, body_inertia and geom_friction (the floor included) is scaled by
1.5^u and every dof_damping by 1.3^u, u ~ U(-3, 3) drawn independently; zero entries stay
zero. A task's parameters are the exponents u. The time step is the original's 0.004 x 4 =
0.016 (Gymnasium's assets use 0.002). 200 steps.

    r = v + 1 - 1e-3 ||a||^2   (the alive bonus is paid on every step, the last one included)

Hopper terminates unless the state is finite, |s[2:]| < 100, height > 0.7 and |angle| < 0.2;
Walker unless 0.8 < height < 2.0 and -1 < angle < 1 (Gymnasium's v5 checks are the same).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from metadiffuser.envs.mujoco_base import MujocoFamily

FIELDS = ("body_mass", "body_inertia", "dof_damping", "geom_friction")
BASES = {"body_mass": 1.5, "body_inertia": 1.5, "dof_damping": 1.3, "geom_friction": 1.5}
LOG_SCALE_LIMIT = 3.0
TIMESTEP = 0.004
CTRL_COST = 1e-3


def locomotion_reward(velocity, action) -> np.ndarray:
    return np.asarray(velocity) + 1.0 - CTRL_COST * np.sum(np.square(action), axis=-1)


class _ParamFamily(MujocoFamily):
    """Shared by Hopper-Param and Walker-Param; subclasses give the env and the field sizes."""

    shapes: dict[str, tuple[int, ...]]

    @property
    def n_params(self) -> int:
        return int(sum(np.prod(s) for s in self.shapes.values()))

    def _sample_params(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-LOG_SCALE_LIMIT, LOG_SCALE_LIMIT, size=(n, self.n_params))

    def multipliers(self, params: np.ndarray) -> dict[str, np.ndarray]:
        """Split the exponent vector into per-field multipliers of the fields' shapes."""
        params = np.asarray(params, dtype=np.float64)
        if params.shape != (self.n_params,):
            raise ValueError(f"{self.name} task parameters must have shape ({self.n_params},), got {params.shape}")
        out, i = {}, 0
        for f in FIELDS:
            size = int(np.prod(self.shapes[f]))
            out[f] = BASES[f] ** params[i : i + size].reshape(self.shapes[f])
            i += size
        return out

    def prepare_model(self, env: gym.Env) -> None:
        env.model.opt.timestep = TIMESTEP
        for f in FIELDS:
            shape = getattr(env.model, f).shape
            if shape != self.shapes[f]:
                raise RuntimeError(f"{self.name}: model field {f} has shape {shape}, expected {self.shapes[f]}")

    def snapshot_model(self, env: gym.Env) -> dict[str, np.ndarray]:
        return {f: getattr(env.model, f).copy() for f in FIELDS}

    def apply_params(self, env: gym.Env, base: dict[str, np.ndarray], params: np.ndarray) -> None:
        for f, mult in self.multipliers(params).items():
            getattr(env.model, f)[:] = base[f] * mult

    def reward(self, info: dict, action: np.ndarray, params: np.ndarray) -> float:
        return float(locomotion_reward(info["x_velocity"], action))

    def expert_features(self, params: np.ndarray) -> np.ndarray:
        return np.asarray(params, dtype=np.float64) / LOG_SCALE_LIMIT

    def param_summary(self, params: np.ndarray) -> float:
        """Mean log-1.5 mass multiplier of the bodies (the world body has no mass)."""
        n = self.shapes["body_mass"][0]
        return float(np.mean(np.asarray(params)[1:n]))


class HopperParamFamily(_ParamFamily):
    """Hopper-v5 (11-D obs, 3-D action) with randomised physics; 40 tasks, 30 train / 10 test."""

    name = "hopper-param"
    gym_id = "Hopper-v5"
    gym_kwargs = {"reset_noise_scale": 5e-3}
    obs_dim = 11
    act_dim = 3
    shapes = {"body_mass": (5,), "body_inertia": (5, 3), "dof_damping": (6,), "geom_friction": (5, 3)}


class WalkerParamFamily(_ParamFamily):
    """Walker2d-v5 (17-D obs, 6-D action) with randomised physics; the right foot's friction is
    set back to the original 0.9 (Gymnasium's v5 asset makes both feet 1.9)."""

    name = "walker-param"
    gym_id = "Walker2d-v5"
    gym_kwargs = {"reset_noise_scale": 5e-3}
    obs_dim = 17
    act_dim = 6
    shapes = {"body_mass": (8,), "body_inertia": (8, 3), "dof_damping": (9,), "geom_friction": (8, 3)}

    def prepare_model(self, env: gym.Env) -> None:
        super().prepare_model(env)
        env.model.geom("foot_geom").friction[0] = 0.9
