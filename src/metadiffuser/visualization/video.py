"""Offscreen rollout videos of the MuJoCo families.

MuJoCo renders without a display through EGL (a GPU) or OSMesa (software; Debian/Ubuntu:
`apt-get install libosmesa6`, then MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa). The backend is
picked before mujoco is imported: MUJOCO_GL if set, else EGL when available, else OSMesa.
"""

from __future__ import annotations

import functools
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch


def choose_gl_backend() -> str:
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    backend = _default_backend()
    os.environ["MUJOCO_GL"] = backend
    if backend == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return backend


INSTALL_HINT = "install OSMesa (Debian/Ubuntu: `sudo apt-get install libosmesa6`) or render on a machine with a GPU and EGL"

# One frame of a one-sphere model: the cheapest real use of the offscreen renderer.
_PROBE = """
import mujoco
m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><light pos='0 0 1'/><geom size='.1'/></worldbody></mujoco>")
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
r = mujoco.Renderer(m, 16, 16)
r.update_scene(d)
assert r.render().shape == (16, 16, 3)
"""


class RenderingUnavailable(ValueError):
    """No offscreen GL backend works here; the message names what to install."""


@functools.lru_cache(maxsize=None)
def _probe(backend: str) -> str | None:
    env = {**os.environ, "MUJOCO_GL": backend}
    if backend == "osmesa":
        env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return "the renderer did not answer within 120 s"
    if res.returncode == 0:
        return None
    # the first exception is the cause (OSMesa missing); later ones are failures of cleanup code
    lines = [ln.strip() for ln in res.stderr.splitlines() if ln.strip()]
    causes = [ln for ln in lines if re.match(r"^[A-Za-z_][\w.]*(Error|Exception)\b", ln)]
    return (causes or lines or [f"exit status {res.returncode}"])[0][:200]


def gl_problem() -> str | None:
    """None when MuJoCo can render offscreen here, else one line that says why and what to install.

    The probe renders a frame in a child process: a missing or broken library (OSMesa absent,
    EGL without a device) surfaces only when a context is made, and a failed attempt would leave
    PyOpenGL bound to the wrong platform in this process."""
    backend = os.environ.get("MUJOCO_GL") or _default_backend()
    error = _probe(backend)
    return None if error is None else f"offscreen rendering is unavailable (MUJOCO_GL={backend}: {error}); {INSTALL_HINT}"


def _default_backend() -> str:
    import ctypes.util

    return "egl" if ctypes.util.find_library("EGL") and os.path.exists("/dev/dri") else "osmesa"


def render_episode(family, task, planner, z: torch.Tensor, out_stem: Path, generator=None, max_steps: int | None = None, size: int = 240) -> Path:
    """Plan one episode of `task` and write it as MP4 (if imageio-ffmpeg is installed) or GIF."""
    problem = gl_problem()
    if problem is not None:
        raise RenderingUnavailable(problem)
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
