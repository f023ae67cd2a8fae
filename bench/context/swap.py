"""On one test task, is it the context that makes a planner fail? Same model, same episodes, other z.

Runs a trained planner on one test task with contexts inferred from different data: that task's
own warm-start data of each quality (several random window draws each, as `evaluate` draws
them), and optionally training tasks' expert data (a context known to be in distribution). The
env seeds match `evaluate`'s for that task and the planner's noise is re-seeded identically for
every context, so the returns differ only through z. Prints the returns per context and each z's
distance to the first one. Usage: python bench/context/swap.py RUN_DIR --task 8 [--seed 0]
[--episodes 3] [--draws 2] [--qualities expert medium random] [--train-tasks 7 9]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from metadiffuser.data.storage import load_task_dataset
from metadiffuser.evaluation.rollout import run_episodes
from metadiffuser.methods.registry import load_agent
from metadiffuser.planning.planner import ReplanningPolicy
from metadiffuser.runs import RunDir, family_of, load_config
from metadiffuser.runtime import seed_everything


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--task", type=int, required=True, help="test task index")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--draws", type=int, default=2, help="random window draws per warm-start quality")
    ap.add_argument("--qualities", nargs="+", default=["expert", "medium", "random"])
    ap.add_argument("--train-tasks", type=int, nargs="*", default=[], help="also the z of these training tasks' expert data")
    args = ap.parse_args()
    torch.set_num_threads(1)
    run = RunDir(args.run)
    cfg = load_config(run)
    family = family_of(cfg)
    test, train = family.test_tasks(), family.train_tasks()
    agent = load_agent(cfg, run, args.seed, torch.device("cpu"))
    E = args.episodes
    sources = [(f"test {args.task} {q} draw {d}", test[args.task], q, d) for q in args.qualities for d in range(args.draws)]
    sources += [(f"train {i} expert", train[i], "expert", 0) for i in args.train_tasks]
    env_seed = 1000 * args.seed + args.task * cfg.eval.episodes_per_task  # evaluate's seeds for this task's episodes
    print(f"{args.run} seed {args.seed}, test task {args.task}, {E} episodes per context (env seeds {env_seed}..), planner {cfg.planner.solver} {cfg.planner.sample_steps}")
    z0 = None
    for name, task, q, d in sources:
        ds = load_task_dataset(run.data, family, task, q)
        z = agent.contexts([ds], torch.Generator().manual_seed(1000 + d))
        z0 = z if z0 is None else z0
        policy = ReplanningPolicy(agent.planner, z.repeat_interleave(E, dim=0), seed_everything(12345 + args.seed))
        rets = run_episodes(family, [test[args.task]], policy, E, seed=env_seed)[0]
        print(f"{name:>26}: returns {' '.join(f'{r:6.1f}' for r in rets)}  mean {np.mean(rets):6.1f}  |z - z_first| {(z - z0).norm().item():.3f}", flush=True)


if __name__ == "__main__":
    main()
