"""How close do the few-step deterministic solvers come to the probability-flow ODE on a trained model?

Plans from states of the test tasks' expert warm-start data (z from that data, as at meta-test time)
with the run's classifier-free guidance but no classifier guide (guide_scale 0, so only the solver
differs), from the same initial noise, and reports each solver's mean and max |plan - reference| in
normalised units, over the whole plan and over the executed action a_0. The reference is
DPM-Solver++(2M) with all K steps (DDIM with all K steps is printed against it, to show how well the
reference itself has converged).

Usage: python bench/planner/solver_error.py RUN_DIR [--seed 0] [--states 16] [--steps 5 10 14 20]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch

from metadiffuser.diagnostics import warm_start_states
from metadiffuser.diffusion.solvers import SolverOptions, randn_on, sample
from metadiffuser.methods.registry import open_agent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--states", type=int, default=16, help="states per test task")
    ap.add_argument("--steps", type=int, nargs="*", default=[5, 10, 14, 20])
    args = ap.parse_args()
    torch.set_num_threads(1)
    run, cfg, family, agent = open_agent(args.run, args.seed)
    planner = agent.planner.with_config(dataclasses.replace(cfg.planner, n_candidates=1, guide_scale=0.0))
    obs_all, z = warm_start_states(run, family, agent, args.states)
    H, D = planner.model.horizon, family.obs_dim + family.act_dim
    cond = torch.zeros(len(obs_all), H, D)
    cond[:, 0, : family.obs_dim] = torch.from_numpy(planner.norms.obs.normalize(obs_all))
    x_top = randn_on(cond.shape, cond.device, torch.Generator().manual_seed(1))
    denoise = planner.denoiser(z)

    @torch.no_grad()
    def solve(**opts) -> torch.Tensor:
        o = SolverOptions(clip_denoised=cfg.planner.clip_denoised, **opts)
        return sample(denoise, planner.diffusion, cond, planner.mask, o, x_init=x_top.clone(), generator=torch.Generator().manual_seed(2))

    K = planner.diffusion.K
    ref = solve(solver="dpm++2m", sample_steps=K)
    print(f"run {args.run} seed {args.seed}: {len(obs_all)} plans, K = {K} ({planner.diffusion.schedule}), omega {cfg.planner.omega}, no guide")
    print("| solver | steps | mean err (plan) | max err (plan) | mean err (a0) |")
    print("|---|---|---|---|---|")

    def row(label: str, n: int, x: torch.Tensor) -> None:
        e, ea = (x - ref).abs(), (x - ref)[:, 0, family.obs_dim :].abs()
        print(f"| {label} | {n} | {e.mean():.4f} | {e.max():.3f} | {ea.mean():.4f} |")

    row("ddim", K, solve(solver="ddim", sample_steps=K))
    for n in args.steps:
        row("ddim", n, solve(solver="ddim", sample_steps=n))
        row("dpm++2m", n, solve(solver="dpm++2m", sample_steps=n))
        row("dpm++2m, first-order last step", n, solve(solver="dpm++2m", sample_steps=n, lower_order_final=True))


if __name__ == "__main__":
    main()
