"""Task families, looked up by name: `get_family("point-robot")`."""

from __future__ import annotations

import functools
from collections.abc import Callable

from metadiffuser.envs.base import Task, TaskFamily
from metadiffuser.envs.point_robot import PointRobotEnv, PointRobotFamily

# The paper's MuJoCo families (CORRO's variants) and the PEARL / rand_param_envs variants beside them.
MUJOCO_FAMILIES = ("cheetah-vel", "cheetah-dir", "ant-dir", "hopper-param", "walker-param", "ant-dir-pearl", "hopper-param-pearl", "walker-param-pearl")


def _mujoco(kind: str) -> TaskFamily:
    """MuJoCo families import lazily, so Point-Robot works without the `mujoco` extra."""
    from metadiffuser.envs import ant, cheetah, param

    return {
        "cheetah-vel": cheetah.CheetahVelFamily,
        "cheetah-dir": cheetah.CheetahDirFamily,
        "ant-dir": ant.AntDirFamily,
        "hopper-param": param.HopperParamFamily,
        "walker-param": param.WalkerParamFamily,
        "ant-dir-pearl": ant.AntDirPearlFamily,
        "hopper-param-pearl": param.HopperParamPearlFamily,
        "walker-param-pearl": param.WalkerParamPearlFamily,
    }[kind]()


def _metaworld(name: str) -> TaskFamily:
    """Meta-World needs its optional extra; importing it is deferred to the first use."""
    from metadiffuser.envs.metaworld import MetaWorldFamily

    return MetaWorldFamily(name)


_REGISTRY: dict[str, Callable[[], TaskFamily]] = {
    "point-robot": lambda: PointRobotFamily("semicircle"),
    "point-robot-square": lambda: PointRobotFamily("square"),
    **{name: functools.partial(_mujoco, name) for name in MUJOCO_FAMILIES},
    **{name: functools.partial(_metaworld, name) for name in ("metaworld-reach", "metaworld-push", "metaworld-pick-place")},
}


def available_families() -> list[str]:
    return sorted(_REGISTRY)


def get_family(name: str) -> TaskFamily:
    """The task family registered under `name`; a clear error lists the known names."""
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown env {name!r}; known: {', '.join(available_families())}") from None
    return factory()


__all__ = ["Task", "TaskFamily", "PointRobotEnv", "PointRobotFamily", "get_family", "available_families"]
