"""Per-task experts against the conditioned one, task by task.

Reads the per-task runs of `metadiffuser expert train-tasks --out DIR` (DIR/task_KK, each with its
progress.jsonl and snapshots), takes each run's best training-time evaluation (3 episodes of its
task) and scores it again on other seeds, beside the conditioned expert on the same task and seeds
(the shipped one, or the `expert.safetensors` exported to `--experts-dir`). Prints a Markdown table
with the means over the tasks and the paper's Oracle, and writes PREFIX.csv / PREFIX.md with `--out`.

    python bench/experts/per_task.py --run runs/experts-tasks/hopper-param [--experts-dir DIR] [--episodes 6]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from metadiffuser.envs.shipped_experts import load_actor, load_shipped_actor
from metadiffuser.evaluation.report import markdown_table, print_table
from metadiffuser.experts.config import read_expert_config
from metadiffuser.experts.distill import task_returns
from metadiffuser.experts.export import RERANK_SEED, best_record, read_progress
from metadiffuser.experts.sac import mujoco_family, snapshot_path

PAPER_ORACLE = {"hopper-param": 429.6, "walker-param": 447.2, "ant-dir": 314.4, "cheetah-vel": -32.4, "cheetah-dir": 943.4}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="the --out of `metadiffuser expert train-tasks`")
    ap.add_argument("--experts-dir", type=Path, default=None, help="the conditioned expert to compare with (default: the shipped one)")
    ap.add_argument("--episodes", type=int, default=6, help="episodes per task for the re-scoring")
    ap.add_argument("--out", type=Path, default=None, help="write PREFIX.csv and PREFIX.md")
    ap.add_argument("--complete-only", action="store_true", help="leave out runs that have not reached their configured steps")
    args = ap.parse_args()
    runs = sorted(p for p in args.run.glob("task_*") if (p / "progress.jsonl").exists())
    if args.complete_only:  # runs stopped before their configured steps are left out
        runs = [p for p in runs if read_progress(p)[-1]["step"] >= read_expert_config(p).steps]
    if not runs:
        raise SystemExit(f"no per-task runs (task_KK/progress.jsonl) under {args.run}")
    env = read_expert_config(runs[0]).env
    family = mujoco_family(env)
    cond_actor = load_actor(args.experts_dir / env / "expert.safetensors", env)[0] if args.experts_dir else load_shipped_actor(env, "expert")
    test = {t.index for t in family.test_tasks()}
    rows = []
    for run in runs:
        cfg = read_expert_config(run)
        records = read_progress(run)
        best = best_record(records)
        actor = load_actor(snapshot_path(run, best["step"]), env)[0]
        seconds = records[-1]["seconds"]
        rows.append(
            {
                "task": cfg.task,
                "split": "test" if cfg.task in test else "train",
                "steps_trained": records[-1]["step"],
                "best_step": best["step"],
                "best_eval": round(best["eval_return"], 2),
                "per_task": round(task_returns(family, actor, [cfg.task], args.episodes, RERANK_SEED)[cfg.task], 2),
                "conditioned": round(task_returns(family, cond_actor, [cfg.task], args.episodes, RERANK_SEED)[cfg.task], 2),
                "env_steps_per_s": round(records[-1]["step"] / seconds, 1) if seconds else float("nan"),
                "init_from": cfg.init_from or "-",
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    lines = markdown_table(rows, list(rows[0])).split("\n")
    for split in ("test", "train"):
        sel = [r for r in rows if r["split"] == split]
        if sel:
            pt, cd = np.mean([r["per_task"] for r in sel]), np.mean([r["conditioned"] for r in sel])
            lines.append(f"\n{split} tasks ({len(sel)}): per-task {pt:.1f}, conditioned {cd:.1f} (paper's Oracle on the test tasks: {PAPER_ORACLE.get(env, '-')})")
    which = f"the expert exported to {args.experts_dir}" if args.experts_dir else "the shipped expert"
    lines.append(f"\n{args.episodes} episodes per task (seeds {RERANK_SEED} + task), deterministic actors, 200 steps; conditioned = {which}.")
    print_table("\n".join(lines), rows, args.out, f"Per-task experts on {env}")


if __name__ == "__main__":
    main()
