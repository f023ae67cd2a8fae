"""Does a trained planner solve one goal, with which solver, and with whose context?

Runs `evaluate`'s planner on one training or test task of a finished run with the z inferred from
one task's expert data (its own by default, or a training task's: an in-distribution z), under a
solver given as ddpm | ddim[:steps[:eta]], and prints the returns and Meta-World successes. It
separates "the context is wrong" (own z fails, a training z works) from "the model cannot do the
task" (fails on a training task with its own z) and a solver's share (DDPM works, DDIM does not).
With --obs-from train:J --obs-dims 4:7 22:25 the z-giving data have those observation dimensions
overwritten by task J's (bench/context/counterfactual.py: does z key on them?).
With --trace FILE.npz the observations and actions of every step are saved (obs [steps, E, obs_dim], act
[steps, E, act_dim]; rows of finished episodes are NaN): what a solver's plans do over an episode.
Usage: python bench/context/goal_probe.py RUN_DIR --seed 1 --task train:0 --solver ddim:10:0 [--episodes 2] [--z train:3]
       [--obs-from train:19 --obs-dims 4:7 22:25] [--trace trace.npz]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from metadiffuser.data.storage import load_task_dataset
from metadiffuser.diagnostics import overwrite, param_slice
from metadiffuser.evaluation.rollout import run_episodes
from metadiffuser.methods.registry import load_agent
from metadiffuser.planning.planner import ReplanningPolicy
from metadiffuser.runs import RunDir, family_of, load_config
from metadiffuser.runtime import seed_everything


def pick(family, name: str):
    """'train:I' or 'test:I' -> (task, index)."""
    split, _, i = name.partition(":")
    if split not in ("train", "test") or not i.isdigit():
        raise SystemExit(f"--task / --z take train:I or test:I, got {name!r}")
    return (family.train_tasks() if split == "train" else family.test_tasks())[int(i)], int(i)


class Tracing:
    """A batch policy that records what it is shown and what it answers, step by step, for E envs."""

    def __init__(self, policy: ReplanningPolicy, envs: int):
        self.policy, self.envs = policy, envs
        self.obs: list[np.ndarray] = []
        self.act: list[np.ndarray] = []

    def __call__(self, obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        actions = self.policy(obs, idx)
        o = np.full((self.envs, obs.shape[1]), np.nan, dtype=np.float32)
        a = np.full((self.envs, actions.shape[1]), np.nan, dtype=np.float32)
        o[idx], a[idx] = obs, actions
        self.obs.append(o)
        self.act.append(a)
        return actions


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--task", default="test:0")
    ap.add_argument("--z", default="", help="the task whose expert data give z (default: --task)")
    ap.add_argument("--solver", default="ddpm", help="ddpm | ddim[:steps[:eta]]")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--obs-from", default="", help="train:J or test:J: overwrite --obs-dims of the z data with this task's")
    ap.add_argument("--obs-dims", nargs="*", default=[], help="observation slices for --obs-from (e.g. 4:7 22:25)")
    ap.add_argument("--trace", type=Path, default=None, help="save every step's observations and actions here (.npz)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    run = RunDir(args.run)
    cfg = load_config(run)
    name, *rest = args.solver.split(":")
    steps = None if name == "ddpm" else int(rest[0]) if rest else 10
    eta = float(rest[1]) if len(rest) > 1 else 0.0
    cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, solver=name, sample_steps=steps, eta=eta))
    family = family_of(cfg)
    (task, idx), (ztask, _) = pick(family, args.task), pick(family, args.z or args.task)
    agent = load_agent(cfg, run, args.seed, torch.device("cpu"))
    data = load_task_dataset(run.data, family, ztask, "expert")
    if args.obs_from:
        data = overwrite(data, [param_slice(d) for d in args.obs_dims], load_task_dataset(run.data, family, pick(family, args.obs_from)[0], "expert"))
    z = agent.contexts([data], torch.Generator().manual_seed(1000))
    E = args.episodes
    policy = Tracing(ReplanningPolicy(agent.planner, z.repeat_interleave(E, dim=0), seed_everything(12345 + args.seed)), E)
    success = np.zeros((1, E), dtype=bool)
    t = time.time()
    env_seed = 1000 * args.seed + idx * cfg.eval.episodes_per_task  # evaluate's seeds for a test task's episodes (as context_swap.py)
    rets = run_episodes(family, [task], policy, E, seed=env_seed, success=success)[0]
    swapped = f" obs {' '.join(args.obs_dims)} from {args.obs_from}" if args.obs_from else ""
    returns = " ".join(f"{r:.1f}" for r in rets)
    print(f"seed {args.seed} {args.task} z={args.z or 'own'}{swapped} {args.solver}: returns {returns}, success {success[0].tolist()} ({time.time() - t:.0f} s)")
    if args.trace:
        np.savez_compressed(args.trace, obs=np.stack(policy.obs), act=np.stack(policy.act), returns=np.asarray(rets))
        print(f"trace -> {args.trace}")


if __name__ == "__main__":
    main()
