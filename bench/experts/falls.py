"""Where an expert's return goes: falls against slow gaits, task by task.

A Walker-Param or Hopper-Param episode ends early when the body falls (its health check), so a
return below the paper's Oracle can come from episodes cut short or from a slow gait on the
episodes that last. For each test task this rolls out the expert (shipped, or exported to
`--experts-dir`, or a per-task run's best snapshot with `--per-task-run`) and reports the mean
return, the share of episodes that fell, the mean episode length, the return per step lived, and
the return the same per-step rate would give over the whole 200 steps (what stopping the falls
alone would be worth).

    python bench/experts/falls.py --env walker-param [--experts-dir DIR] [--per-task-run DIR] [--episodes 6] [--out PREFIX]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from metadiffuser.data.collect import rollout
from metadiffuser.envs.shipped_experts import load_actor, load_shipped_actor
from metadiffuser.evaluation.report import markdown_table, print_table
from metadiffuser.experts.distill import best_snapshot
from metadiffuser.experts.export import RERANK_SEED
from metadiffuser.experts.sac import expert_policy, mujoco_family

HORIZON = 200


def task_row(family, task, actor, episodes: int) -> dict:
    eps = rollout(family, task, expert_policy(family, actor), episodes, RERANK_SEED + task.index)
    returns = np.array([ep.episode_return for ep in eps])
    lengths = np.array([len(ep) for ep in eps])
    fell = np.array([bool(ep.terminations.any()) for ep in eps])
    per_step = float(returns.sum() / lengths.sum())
    return {
        "task": task.index,
        "return": round(float(returns.mean()), 2),
        "fell": round(float(fell.mean()), 3),
        "mean_length": round(float(lengths.mean()), 1),
        "return_per_step": round(per_step, 4),
        "return_if_no_falls": round(per_step * HORIZON, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="walker-param")
    ap.add_argument("--experts-dir", type=Path, default=None, help="an exported expert (default: the shipped one)")
    ap.add_argument("--per-task-run", type=Path, default=None, help="instead: each test task's per-task run DIR/task_KK (its best snapshot)")
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--out", type=Path, default=None, help="write PREFIX.csv and PREFIX.md")
    args = ap.parse_args()
    family = mujoco_family(args.env)
    if args.experts_dir is not None:
        conditioned = load_actor(args.experts_dir / args.env / "expert.safetensors", args.env)[0]
    else:
        conditioned = load_shipped_actor(args.env, "expert")
    rows = []
    for task in family.test_tasks():
        actor = conditioned
        if args.per_task_run is not None:
            run = args.per_task_run / f"task_{task.index:02d}"
            if not (run / "progress.jsonl").exists():
                continue
            actor = best_snapshot(run, args.env)
        rows.append(task_row(family, task, actor, args.episodes))
        print(rows[-1], flush=True)
    if not rows:
        raise SystemExit(f"no per-task runs of test tasks under {args.per_task_run}")
    cols = list(rows[0])
    mean = {"task": "mean", **{c: float(np.mean([r[c] for r in rows])) for c in cols[1:]}}
    lines = markdown_table([*rows, mean], cols).split("\n")
    which = f"per-task runs under {args.per_task_run}" if args.per_task_run else (f"the expert exported to {args.experts_dir}" if args.experts_dir else "the shipped expert")
    lines.append(f"\n{args.env}, {which}: {args.episodes} episodes per test task (seeds {RERANK_SEED} + task), deterministic actor, {HORIZON} steps.")
    print_table("\n".join(lines), rows, args.out, f"Falls and gait: {args.env}")


if __name__ == "__main__":
    main()
