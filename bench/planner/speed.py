"""Planner cost: milliseconds per environment step with all test tasks' episodes in one batch.

Usage: python bench/planner/speed.py RUN_DIR [--seed 0] [--steps 20] [--episodes-per-task 1]
       [--settings ddpm ddim:10 ddim:5:c2 dpm++2m:5] [--rounds 3] [--threads 1]
Times each setting (`metadiffuser bench`'s solver[:steps][:warmF][:noguide][:cN], N candidate plans; default DDPM over all K steps and
DDIM with 10 steps, each with the run's CFG and guide settings) on the same trained model, in
turns over `--rounds` rounds so that a change in the machine's load reaches every setting alike,
and prints a table with the median over rounds.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from metadiffuser.commands.bench import parse_setting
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
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=20, help="timed planner calls per setting and round")
    ap.add_argument("--episodes-per-task", type=int, default=1)
    ap.add_argument("--settings", nargs="+", default=["ddpm", "ddim:10"], help="solver[:steps][:warmF][:noguide][:cN], as `metadiffuser bench --settings`")
    ap.add_argument("--rounds", type=int, default=1, help="rounds of timing, the settings in turn within each")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    run = RunDir(args.run)
    cfg = load_config(run)
    fam = family_of(cfg)
    n_envs = len(fam.test_tasks()) * args.episodes_per_task
    base = load_agent(cfg, run, args.seed, torch.device("cpu")).planner
    configs = [dataclasses.replace(cfg.planner, **parse_setting(s)) for s in args.settings]
    planners = [Planner(base.model, base.diffusion, base.norms, base.context, pc, fam.obs_dim, fam.act_dim) for pc in configs]
    times: list[list[float]] = [[] for _ in planners]
    for _ in range(args.rounds):
        for i, p in enumerate(planners):
            times[i].append(time_planner(p, n_envs, fam.obs_dim, cfg.context.z_dim, args.steps))
    rows = []
    for pc, ms in zip(configs, times):
        k = cfg.diffusion.n_steps if pc.sample_steps is None else pc.sample_steps
        rows.append(f"| {pc.solver} | {k} | {n_envs} | {pc.n_candidates} | {pc.omega} | {pc.guide_scale} | {np.median(ms):.1f} |")
    print(f"torch threads {torch.get_num_threads()}, env {cfg.env}, run {args.run}, seed {args.seed}, median of {args.rounds} round(s)")
    print("| solver | denoising steps | parallel envs | candidates | omega | guide scale | ms per env step |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
