"""What does each solver do to the executed action a_0? (Why deterministic DDIM fails on Meta-World.)

Plans from states of the test tasks' expert warm-start data (z from that data, as at meta-test time)
with the run's classifier-free guidance but no classifier guide (guide_scale 0: only the solver differs),
and compares each solver's a_0, in env units clipped to the action box, with the action the data took in
that state: per action dimension the mean |a|, the share of near-saturated entries (|a| > 0.9; the
scripted Meta-World experts saturate) and the mean error against the data's action. A solver that
averages over modes shows here as a smaller |a| and fewer saturated entries than the data.
Each stochastic solver is drawn --draws times from different noise (its mean over draws is printed too,
to show what averaging would do).

Usage: python bench/planner/solver_actions.py RUN_DIR [--seed 0] [--states 8] [--draws 4]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch

from metadiffuser.data.storage import load_datasets
from metadiffuser.diffusion.solvers import SolverOptions, randn_on, sample
from metadiffuser.methods.registry import load_agent
from metadiffuser.runs import RunDir, family_of, load_config
from metadiffuser.runtime import resolve_device

SOLVERS: dict[str, dict[str, Any]] = {
    "ddpm": dict(solver="ddpm"),
    "ddim eta 1, 10 steps": dict(solver="ddim", sample_steps=10, eta=1.0),
    "ddim eta 0, all K": dict(solver="ddim", eta=0.0),
    "ddim eta 0, 10 steps": dict(solver="ddim", sample_steps=10, eta=0.0),
}


def paired_states(run: RunDir, family, agent, per_task: int) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
    """`per_task` (state, action) pairs from each test task's expert warm-start data and that task's z."""
    warm = load_datasets(run.data, family, family.test_tasks(), "expert")
    z_task = agent.contexts(warm, torch.Generator().manual_seed(0))
    rng = np.random.default_rng(0)
    obs, act, zs = [], [], []
    for j, ds in enumerate(warm):
        states = np.concatenate([e.observations[:-1] for e in ds.episodes])
        actions = np.concatenate([e.actions for e in ds.episodes])
        pick = rng.integers(0, len(states), per_task)
        obs.append(states[pick])
        act.append(actions[pick])
        zs.append(z_task[j : j + 1].expand(per_task, -1))
    return np.concatenate(obs).astype(np.float32), np.concatenate(act).astype(np.float32), torch.cat(zs)


def stats_row(label: str, a: np.ndarray, data: np.ndarray | None) -> str:
    """One Markdown row: per dimension mean |a|, saturated share, and mean |a - data|."""
    mag = " / ".join(f"{v:.2f}" for v in np.abs(a).mean(0))
    sat = " / ".join(f"{v:.0%}" for v in (np.abs(a) > 0.9).mean(0))
    err = "-" if data is None else " / ".join(f"{v:.2f}" for v in np.abs(a - data).mean(0))
    return f"| {label} | {mag} | {sat} | {err} |"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--states", type=int, default=8, help="states per test task")
    ap.add_argument("--draws", type=int, default=4, help="noise draws per solver")
    args = ap.parse_args()
    run = RunDir(args.run)
    cfg = load_config(run)
    family = family_of(cfg)
    torch.set_num_threads(1)
    agent = load_agent(cfg, run, args.seed, resolve_device(cfg.device))
    planner = agent.planner.with_config(dataclasses.replace(cfg.planner, n_candidates=1, guide_scale=0.0))
    obs, data_act, z = paired_states(run, family, agent, args.states)
    H, D = planner.model.horizon, family.obs_dim + family.act_dim
    cond = torch.zeros(len(obs), H, D)
    cond[:, 0, : family.obs_dim] = torch.from_numpy(planner.norms.obs.normalize(obs))
    denoise = planner.denoiser(z)

    @torch.no_grad()
    def a0(opts: dict, draw: int) -> np.ndarray:
        o = SolverOptions(clip_denoised=cfg.planner.clip_denoised, **opts)
        x_top = randn_on(cond.shape, cond.device, torch.Generator().manual_seed(1 + draw))
        x = sample(denoise, planner.diffusion, cond, planner.mask, o, x_init=x_top, generator=torch.Generator().manual_seed(100 + draw))
        act = planner.norms.act.unnormalize(x[:, 0, family.obs_dim :].numpy())
        return np.clip(act, -1.0, 1.0)  # the action box every family shares, as the planner clips

    print(f"run {args.run} seed {args.seed}: {len(obs)} states x {args.draws} draws, K = {planner.diffusion.K}, omega {cfg.planner.omega}, no guide")
    print("| a_0 from | mean abs a (per dim) | abs a > 0.9 | mean abs error to the data's a |")
    print("|---|---|---|---|")
    print(stats_row("the data", data_act, None))
    for label, opts in SOLVERS.items():
        draws = [a0(opts, d) for d in range(args.draws)]
        print(stats_row(label, np.concatenate(draws), np.tile(data_act, (args.draws, 1))))
        if opts.get("eta", 1.0) > 0:
            print(stats_row(f"{label}, mean of the draws", np.mean(draws, 0), data_act))


if __name__ == "__main__":
    main()
