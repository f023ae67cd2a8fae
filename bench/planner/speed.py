"""Planner cost: milliseconds per environment step with all test tasks' episodes in one batch.

Usage: python bench/planner/speed.py RUN_DIR [--seed 0] [--steps 20] [--episodes-per-task 1]
Times DDPM over all K steps and DDIM with 10 steps (each with the run's CFG, guide and
candidate settings), on the same trained model and the same machine, and prints a table.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from metadiffuser.methods.registry import load_agent
from metadiffuser.planning.planner import Planner
from metadiffuser.runs import RunDir, family_of, load_config


def time_planner(planner: Planner, n_envs: int, obs_dim: int, z_dim: int, steps: int) -> float:
    rng = np.random.default_rng(0)
    z = torch.randn(n_envs, z_dim)
    g = torch.Generator().manual_seed(0)
    planner.act(rng.normal(size=(n_envs, obs_dim)).astype(np.float32), z, g)  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        planner.act(rng.normal(size=(n_envs, obs_dim)).astype(np.float32), z, g)
    return 1000 * (time.perf_counter() - t0) / steps


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--episodes-per-task", type=int, default=1)
    args = ap.parse_args()
    run = RunDir(args.run)
    cfg = load_config(run)
    fam = family_of(cfg)
    n_envs = len(fam.test_tasks()) * args.episodes_per_task
    base = load_agent(cfg, run, args.seed, torch.device("cpu")).planner
    rows = []
    for solver, steps in (("ddpm", None), ("ddim", 10)):
        pc = dataclasses.replace(cfg.planner, solver=solver, sample_steps=steps)
        p = Planner(base.model, base.diffusion, base.norms, base.context, pc, fam.obs_dim, fam.act_dim)
        ms = time_planner(p, n_envs, fam.obs_dim, cfg.context.z_dim, args.steps)
        k = cfg.diffusion.n_steps if steps is None else steps
        rows.append(f"| {solver} | {k} | {n_envs} | {pc.n_candidates} | {pc.omega} | {pc.guide_scale} | {ms:.1f} |")
    print(f"torch threads {torch.get_num_threads()}, env {cfg.env}, run {args.run}")
    print("| solver | denoising steps | parallel envs | candidates | omega | guide scale | ms per env step |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
