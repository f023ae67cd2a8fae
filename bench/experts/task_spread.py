"""How much of a conditioned expert's weakness is the spread of the family's tasks?

Trains the family's SAC expert (its default settings: backend, shaping) on tasks whose parameter
exponents are scaled by `--scale` (0: every episode is the nominal, unrandomised robot; 1: the
family's distribution, as `metadiffuser expert train`), and every 10k steps (`--every`) evaluates the actor on
the nominal task (2 episodes), on the test tasks scaled the same way and on the real test tasks (one
episode each), with the benchmark's reward. With `--test-task K` every training episode is test task K
instead (a per-task expert, as the paper's), and its return on that task is reported too (the
scaled-test column is then left out). `--set key=value` changes a field of the family's ExpertConfig
(e.g. CORRO's recipe: `--set ent_coef=0.2 --set train_freq=2 --set train_shaping=`). One JSON line per
evaluation goes to stdout and `--out`.

    python bench/experts/task_spread.py --env hopper-param --scale 0 --steps 80000 --out hop-nominal.jsonl
    python bench/experts/task_spread.py --env hopper-param --test-task 0 --steps 80000

`--init-from RUN` starts from the learner state of an expert run (`metadiffuser expert train --out
RUN`: actor, critics, entropy coefficient, not its replay buffer) with that run's settings (then
`--set`): a per-task fine-tune of the conditioned expert.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from metadiffuser.data.collect import rollout
from metadiffuser.envs.base import Task
from metadiffuser.experts.config import ExpertConfig, read_expert_config
from metadiffuser.experts.sac import TaskSamplingEnv, actor_snapshot, default_expert_config, expert_policy, make_model, mujoco_family
from metadiffuser.experts.train_state import load_learner_state


class ScaledTasks(TaskSamplingEnv):
    """Training episodes on the family's distribution with every exponent multiplied by `scale`."""

    def __init__(self, family, seed: int, shaping: str, scale: float, fixed: np.ndarray | None = None):
        self.scale, self.fixed = scale, fixed
        super().__init__(family, seed, shaping)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)  # draws the task (and a reset seed), then scale it
        self.params = self.params * self.scale if self.fixed is None else self.fixed
        self.env.set_params(self.params)
        obs, info = self.env.reset(seed=int(self.rng.integers(2**31)))
        return self._obs(obs), info


def mean_return(family, tasks: list[Task], policy, n: int, seed: int) -> float:
    """Mean return of `n` episodes per task; task i's episodes start from seed + i."""
    return float(np.mean([ep.episode_return for i, t in enumerate(tasks) for ep in rollout(family, t, policy, n, seed + i)]))


def with_settings(cfg: ExpertConfig, settings: list[str]) -> ExpertConfig:
    """`cfg` with `key=value` overrides, each value parsed as the field's current type."""
    fields = {f.name for f in dataclasses.fields(cfg)}
    changes: dict = {}
    for item in settings:
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            raise SystemExit(f"--set {item!r}: expected key=value with key one of {sorted(fields)}")
        current = getattr(cfg, key)
        if isinstance(current, tuple):
            changes[key] = tuple(int(v) for v in value.split(",") if v)
        elif isinstance(current, bool):  # bool("False") is True
            changes[key] = value.lower() in ("1", "true", "yes")
        else:
            changes[key] = type(current)(value)
    return dataclasses.replace(cfg, **changes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="hopper-param")
    ap.add_argument("--scale", type=float, default=0.0)
    ap.add_argument("--steps", type=int, default=80_000)
    ap.add_argument("--every", type=int, default=10_000, help="env steps between evaluations")
    ap.add_argument("--test-task", type=int, default=None, help="train on this test task only (a per-task expert)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="change an ExpertConfig field (repeatable)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--init-from", type=Path, default=None, metavar="RUN", help="start from this expert run's learner state (a fine-tune)")
    args = ap.parse_args()
    family = mujoco_family(args.env)
    base = read_expert_config(args.init_from) if args.init_from else default_expert_config(args.env)
    if base.env != args.env:
        raise SystemExit(f"--init-from {args.init_from} is a {base.env} expert, not {args.env}")
    cfg = with_settings(dataclasses.replace(base, steps=args.steps, threads=1), args.set)
    print(json.dumps({"config": cfg.to_json(), "scale": args.scale, "test_task": args.test_task}), flush=True)
    torch.set_num_threads(1)
    test = family.test_tasks()
    own = test[args.test_task] if args.test_task is not None else None
    model = make_model(cfg, ScaledTasks(family, cfg.seed, cfg.train_shaping, args.scale, None if own is None else own.params), "cpu")
    if args.init_from:
        load_learner_state(args.init_from, model, cfg)
    nominal = Task(family.name, 0, np.zeros_like(test[0].params))
    t0 = time.time()
    for k in range(args.steps // args.every):
        model.learn(args.every, reset_num_timesteps=False)
        policy = expert_policy(family, actor_snapshot(model, family, cfg))
        rec = {
            "step": (k + 1) * args.every,
            "nominal": mean_return(family, [nominal], policy, 2, seed=5),
            **({"scaled_test": mean_return(family, [Task(t.family, t.index, t.params * args.scale) for t in test], policy, 1, seed=7)} if own is None else {}),
            "test": mean_return(family, test, policy, 1, seed=7),
            **({} if own is None else {"own_task": mean_return(family, [own], policy, 3, seed=11)}),
            "seconds": round(time.time() - t0),
        }
        print(json.dumps(rec), flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(rec) + "\n")


if __name__ == "__main__":
    main()
