"""Offscreen rollout videos of the MuJoCo families.

MuJoCo renders without a display through EGL (a GPU) or OSMesa (software; Debian/Ubuntu:
`apt-get install libosmesa6`, then MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa). The backend is
picked before mujoco is imported: MUJOCO_GL if set, else EGL when available, else OSMesa.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch


def choose_gl_backend() -> str:
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    import ctypes.util

    backend = "egl" if ctypes.util.find_library("EGL") and os.path.exists("/dev/dri") else "osmesa"
    os.environ["MUJOCO_GL"] = backend
    if backend == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return backend


def render_episode(family, task, planner, z: torch.Tensor, out_stem: Path, generator=None, max_steps: int | None = None, size: int = 240) -> Path:
    """Plan one episode of `task` and write it as MP4 (if imageio-ffmpeg is installed) or GIF."""
    choose_gl_backend()
    import imageio.v2 as imageio

    from metadiffuser.planning.planner import ReplanningPolicy

    # the assets' tracking camera follows the body (the default free camera lets it run out of view)
    env = family.make_env(task, render_mode="rgb_array", width=size, height=size, camera_name="track")
    obs, _ = env.reset(seed=0)
    policy = ReplanningPolicy(planner, z, generator)
    frames = [env.render()]
    steps = max_steps or family.episode_length
    for _ in range(steps):
        a = policy(np.asarray(obs, np.float32)[None], np.array([0]))[0]
        obs, _, term, trunc, _ = env.step(a)
        frames.append(env.render())
        if term or trunc:
            break
    env.close()
    try:
        import imageio_ffmpeg  # noqa: F401

        path = Path(str(out_stem) + ".mp4")
        imageio.mimwrite(path, frames, fps=int(round(1 / env.unwrapped.dt)))
    except ImportError:
        path = Path(str(out_stem) + ".gif")
        imageio.mimwrite(path, frames[::2], duration=2 * env.unwrapped.dt, loop=0)
    return path
