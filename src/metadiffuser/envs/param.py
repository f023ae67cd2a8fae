"""Hopper-Param and Walker-Param: CORRO's variants (the paper's) and rand_param_envs' (`-pearl`).

Every randomised element is scaled by 1.5^u (body_mass, body_inertia, geom_friction, the floor
included) or 1.3^u (dof_damping), u ~ U(-3, 3) drawn independently; zero entries stay zero. A
task's parameters are the exponents u of the fields the variant randomises, in `fields` order.
The time step is the original's 0.004 (Gymnasium's assets use 0.002). 200 steps.

CORRO's variants (environments/mujoco/rand_param_envs/*_rand_params.py), the paper's data:

    hopper-param: all four fields; r = v - 1e-3 ||a||^2 (no alive bonus); never terminates;
                  obs 12-D = qpos (x included) + qvel, unclipped; frame_skip 4 (dt 0.016)
    walker-param: body_mass and geom_friction only; r = v + 1 - 1e-3 ||a||^2; ends when the torso
                  height qpos[1] <= 0.5; obs 18-D = qpos + qvel, unclipped; frame_skip 4 (dt 0.016)

Walker's frame skip: walker2d_rand_params.py passes 5, but rand_param_envs' RandomEnv.__init__ calls
MujocoEnv.__init__(self, file_name, 4) whatever it is given, so CORRO's Walker (and the paper's data)
ran at frame_skip 4, as every other rand_param_envs family.

rand_param_envs' variants (`hopper-param-pearl`, `walker-param-pearl`): all four fields,
r = v + 1 - 1e-3 ||a||^2, dt 0.016, Gymnasium's observations (11-D / 17-D, qvel clipped) and
terminations (Hopper: finite, |s[2:]| < 100, height > 0.7, |angle| < 0.2; Walker: 0.8 < height < 2
and -1 < angle < 1).

Walker's right foot friction is set back to the original 0.9 (Gymnasium's v5 asset makes both 1.9).
"""

from __future__ import annotations

import numpy as np

from metadiffuser.envs.mujoco_base import MujocoFamily, SimEnv

FIELDS = ("body_mass", "body_inertia", "dof_damping", "geom_friction")
BASES = {"body_mass": 1.5, "body_inertia": 1.5, "dof_damping": 1.3, "geom_friction": 1.5}
LOG_SCALE_LIMIT = 3.0
TIMESTEP = 0.004
CTRL_COST = 1e-3


def locomotion_reward(velocity, action, alive_bonus: float = 1.0) -> np.ndarray:
    return np.asarray(velocity) + alive_bonus - CTRL_COST * np.sum(np.square(action), axis=-1)


class _ParamFamily(MujocoFamily):
    """Shared by the -Param families; subclasses give the env, the randomised fields and their sizes."""

    shapes: dict[str, tuple[int, ...]]
    fields: tuple[str, ...] = FIELDS
    alive_bonus = 1.0
    corro_set_size = 8  # the tasks differ in dynamics only

    @property
    def n_params(self) -> int:
        return int(sum(np.prod(self.shapes[f]) for f in self.fields))

    def _sample_params(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-LOG_SCALE_LIMIT, LOG_SCALE_LIMIT, size=(n, self.n_params))

    def multipliers(self, params: np.ndarray) -> dict[str, np.ndarray]:
        """Split the exponent vector into per-field multipliers of the fields' shapes."""
        params = np.asarray(params, dtype=np.float64)
        if params.shape != (self.n_params,):
            raise ValueError(f"{self.name} task parameters must have shape ({self.n_params},), got {params.shape}")
        out, i = {}, 0
        for f in self.fields:
            size = int(np.prod(self.shapes[f]))
            out[f] = BASES[f] ** params[i : i + size].reshape(self.shapes[f])
            i += size
        return out

    def prepare_model(self, env: SimEnv) -> None:
        env.model.opt.timestep = TIMESTEP
        for f in FIELDS:
            shape = getattr(env.model, f).shape
            if shape != self.shapes[f]:
                raise RuntimeError(f"{self.name}: model field {f} has shape {shape}, expected {self.shapes[f]}")

    def snapshot_model(self, env: SimEnv) -> dict[str, np.ndarray]:
        return {f: getattr(env.model, f).copy() for f in self.fields}

    def apply_params(self, env: SimEnv, base: dict[str, np.ndarray], params: np.ndarray) -> None:
        for f, mult in self.multipliers(params).items():
            getattr(env.model, f)[:] = base[f] * mult

    def reward(self, info: dict, action: np.ndarray, params: np.ndarray) -> float:
        return float(locomotion_reward(info["x_velocity"], action, self.alive_bonus))

    def expert_features(self, params: np.ndarray) -> np.ndarray:
        return np.asarray(params, dtype=np.float64) / LOG_SCALE_LIMIT

    def param_summary(self, params: np.ndarray) -> float:
        """Mean log-1.5 mass multiplier of the bodies (the world body has no mass)."""
        n = self.shapes["body_mass"][0]
        return float(np.mean(np.asarray(params)[1:n]))


def _walker_prepare_model(self, env: SimEnv) -> None:
    """The original right-foot friction 0.9 (Gymnasium's v5 Walker asset makes both feet 1.9)."""
    _ParamFamily.prepare_model(self, env)
    env.model.geom("foot_geom").friction[0] = 0.9


class _CorroObservation:
    """CORRO's -Param observation: the full qpos (absolute x included) and qvel, unclipped."""

    def observation(self, obs: np.ndarray, env: SimEnv) -> np.ndarray:
        data = env.unwrapped.data
        return np.concatenate([data.qpos, data.qvel]).astype(np.float32)


HOPPER_SHAPES = {"body_mass": (5,), "body_inertia": (5, 3), "dof_damping": (6,), "geom_friction": (5, 3)}
WALKER_SHAPES = {"body_mass": (8,), "body_inertia": (8, 3), "dof_damping": (9,), "geom_friction": (8, 3)}


class HopperParamFamily(_CorroObservation, _ParamFamily):
    """CORRO's Hopper-Param (the paper's): no alive bonus, no termination, 12-D observation."""

    name = "hopper-param"
    variant = "corro"
    gym_id = "Hopper-v5"
    gym_kwargs = {"reset_noise_scale": 5e-3, "terminate_when_unhealthy": False}
    obs_dim = 12
    act_dim = 3
    shapes = HOPPER_SHAPES
    alive_bonus = 0.0


class WalkerParamFamily(_CorroObservation, _ParamFamily):
    """CORRO's Walker-Param (the paper's): mass and friction vary, frame_skip 4 (dt 0.016), ends at
    torso height <= 0.5, 18-D observation."""

    name = "walker-param"
    variant = "corro"
    gym_id = "Walker2d-v5"
    gym_kwargs = {"reset_noise_scale": 5e-3, "frame_skip": 4, "terminate_when_unhealthy": False}
    obs_dim = 18
    act_dim = 6
    shapes = WALKER_SHAPES
    fields = ("body_mass", "geom_friction")
    min_height = 0.5

    prepare_model = _walker_prepare_model

    def terminated(self, env: SimEnv, gym_terminated: bool) -> bool:
        return bool(env.unwrapped.data.qpos[1] <= self.min_height)


class HopperParamPearlFamily(_ParamFamily):
    """rand_param_envs' Hopper-Param on Hopper-v5 (11-D obs, 3-D action); 40 tasks, 30 / 10."""

    name = "hopper-param-pearl"
    variant = "pearl"
    gym_id = "Hopper-v5"
    gym_kwargs = {"reset_noise_scale": 5e-3}
    obs_dim = 11
    act_dim = 3
    shapes = HOPPER_SHAPES


class WalkerParamPearlFamily(_ParamFamily):
    """rand_param_envs' Walker-Param on Walker2d-v5 (17-D obs, 6-D action)."""

    name = "walker-param-pearl"
    variant = "pearl"
    gym_id = "Walker2d-v5"
    gym_kwargs = {"reset_noise_scale": 5e-3}
    obs_dim = 17
    act_dim = 6
    shapes = WALKER_SHAPES

    prepare_model = _walker_prepare_model
