"""`metadiffuser expert train|train-tasks|distill|export`: train a family's SAC expert (resumable),
one expert per task (each in OUT/task_KK), distil those into one conditioned expert, ship the best
snapshot."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import tyro

from metadiffuser.experts.config import ExpertConfig
from metadiffuser.experts.distill import DistillConfig, default_distill_config, distill_run
from metadiffuser.experts.export import export_expert
from metadiffuser.experts.sac import default_expert_config, default_task_config, mujoco_family, train_expert

ACTIONS = ("train", "train-tasks", "distill", "export")


def main(argv: list[str]) -> int:
    """`metadiffuser expert train|train-tasks|distill|export ARGS`."""
    if any(a in ("-h", "--help") for a in argv) and argv[0] not in ACTIONS:
        print("usage: metadiffuser expert train|train-tasks|distill|export [--env E] [--out DIR] [...]; `metadiffuser expert train --help` lists the SAC settings")
        return 0
    if not argv or argv[0] not in ACTIONS:
        print(f"metadiffuser expert: choose one of {', '.join(ACTIONS)}", file=sys.stderr)
        return 2
    action, rest = argv[0], argv[1:]
    pre = argparse.ArgumentParser(prog=f"metadiffuser expert {action}", add_help=False)
    pre.add_argument("--env", default="cheetah-vel")
    out_help = "train/export: the run (default: runs/experts/ENV); train-tasks/distill: the per-task runs' folder (default: runs/experts-tasks/ENV)"
    pre.add_argument("--out", type=Path, default=None, help=out_help)
    dest_help = "export: weights folder (default: the package's shipped weights); distill: where <env>/expert.safetensors goes (default: runs/experts-distilled)"
    pre.add_argument("--dest", type=Path, default=None, help=dest_help)
    pre.add_argument("--quiet", action="store_true")
    pre.add_argument("--rerank", type=int, default=3, help="export: evaluate the N best snapshots again, keep the best (0: off)")
    pre.add_argument("--tasks", type=int, nargs="+", default=None, help="train-tasks: which tasks (Task.index; default: all), one expert each in OUT/task_KK")
    known, rest = pre.parse_known_args(rest)
    if any(a in ("-h", "--help") for a in rest):
        print(pre.format_help())
        if action == "export":
            return 0
    runs = Path("runs")
    out = known.out or runs / ("experts-tasks" if action in ("train-tasks", "distill") else "experts") / known.env
    if action == "export":
        export_expert(out, known.dest, rerank=known.rerank)
        return 0
    if action == "distill":  # OUT: the train-tasks folder; DEST: where <env>/expert.safetensors goes
        dcfg = tyro.cli(DistillConfig, default=default_distill_config(known.env), args=rest, prog="metadiffuser expert distill", config=(tyro.conf.FlagConversionOff,))
        distill_run(out, known.dest or runs / "experts-distilled", dcfg)
        return 0
    # train-tasks: the family's per-task recipe, starting from `expert train`'s default run
    base = default_expert_config(known.env) if action == "train" else default_task_config(known.env, str(runs / "experts" / known.env))
    cfg = tyro.cli(ExpertConfig, default=base, args=rest, prog="metadiffuser expert train", config=(tyro.conf.FlagConversionOff,))
    if action == "train":
        train_expert(cfg, out, progress=not known.quiet)
        return 0
    tasks = known.tasks if known.tasks is not None else [t.index for t in mujoco_family(known.env).all_tasks()]
    for k in tasks:  # each resumes or skips on its own: rerun the same command to continue
        train_expert(dataclasses.replace(cfg, task=k), out / f"task_{k:02d}", progress=not known.quiet)
    return 0
