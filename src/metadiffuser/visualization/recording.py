"""Episodes recorded with the plans made at every step, and open-loop replays of a plan's actions."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from metadiffuser.envs.base import Task, TaskFamily
from metadiffuser.planning.planner import Planner, ReplanningPolicy


@dataclass
class RecordedEpisode:
    task: Task
    states: np.ndarray  # [T + 1, obs_dim] visited states
    actions: np.ndarray  # [T, act_dim]
    plans: np.ndarray  # [T, H, obs_dim + act_dim] the executed (best) plan at each step, env units
    ret: float
    env_states: list  # simulator snapshots before each step (for open-loop replays)


def unnormalize_plans(planner: Planner, plans: torch.Tensor) -> np.ndarray:
    """Normalised plans [..., H, obs_dim + act_dim] back in the env's units (numpy)."""
    x = plans.cpu().numpy()
    o = planner.obs_dim
    return np.concatenate([planner.norms.obs.unnormalize(x[..., :o]), planner.norms.act.unnormalize(x[..., o:])], axis=-1)


def record_episodes(
    family: TaskFamily, tasks: list[Task], planner: Planner, z: torch.Tensor, seed: int, generator: torch.Generator, max_steps: int | None = None
) -> list[RecordedEpisode]:
    """One planned episode per task (z[i] is task i's context), every step's plan kept; at
    most `max_steps` steps of it."""
    envs = [family.make_env(t) for t in tasks]
    obs = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]).astype(np.float32)
    policy = ReplanningPolicy(planner, z, generator)
    rec: list[dict[str, Any]] = [{"s": [o.copy()], "a": [], "p": [], "r": 0.0, "snap": []} for o in obs]
    active = np.arange(len(envs))
    t = 0
    while len(active) and (max_steps is None or t < max_steps):
        t += 1
        for j in active:
            rec[j]["snap"].append(family.snapshot_state(envs[j]))
        actions = policy(obs[active], active)
        assert policy.plans is not None  # set by the call above
        plans = unnormalize_plans(planner, policy.plans[torch.as_tensor(active)])
        still = []
        for a, p, j in zip(actions, plans, active):
            o, r, term, trunc, _ = envs[j].step(a)
            obs[j] = o
            rec[j]["s"].append(np.asarray(o, np.float32))
            rec[j]["a"].append(a)
            rec[j]["p"].append(p)
            rec[j]["r"] += float(r)
            if not (term or trunc):
                still.append(j)
        active = np.asarray(still, dtype=int)
    for env in envs:
        env.close()
    return [RecordedEpisode(t, np.stack(r["s"]), np.stack(r["a"]), np.stack(r["p"]), r["r"], r["snap"]) for t, r in zip(tasks, rec)]


def replay_open_loop(family: TaskFamily, task: Task, snapshot, actions: np.ndarray) -> np.ndarray:
    """The states the env reaches from `snapshot` under `actions` [H, act_dim], executed blind.
    Returns [H, obs_dim]: s_0 (the snapshot's) and the states after the first H - 1 actions."""
    env = family.make_env(task)
    env.reset(seed=0)
    obs = family.restore_state(env, snapshot)
    out = [obs]
    for a in actions[:-1]:
        obs, _, term, _, _ = env.step(a)
        out.append(np.asarray(obs, np.float32))
        if term:
            break
    env.close()
    while len(out) < len(actions):  # an episode that ended: hold the last state
        out.append(out[-1])
    return np.stack(out)
