"""How far do lambda and the guide scale move the executed action a_0?

Plans from the states of the test tasks' expert warm-start data (z from that data, as at meta-test
time) with the run's planner settings, once per setting with the same noise, and reports the mean
|a_0(setting) - a_0(reference)| in normalised action units (a single best candidate: n_candidates 1,
so that candidate selection does not hide the guide's effect) and the predicted return J of the plans.

Usage: python bench/planner/guide_effect.py RUN_DIR [--seed 0] [--states 64] [--scales 10 100]
(`--scales`: extra rows at those guide scales, with lambda 0 and with lambda 2).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch

from metadiffuser.diagnostics import warm_start_states
from metadiffuser.methods.registry import open_agent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--states", type=int, default=64, help="states per test task")
    ap.add_argument("--scales", type=float, nargs="*", default=[], help="extra guide scales to try (each with lambda 0 and 2)")
    args = ap.parse_args()
    run, cfg, family, agent = open_agent(args.run, args.seed)
    obs_all, z_all = warm_start_states(run, family, agent, args.states)
    base = dataclasses.replace(cfg.planner, n_candidates=1)

    def plan(**changes):
        planner = agent.planner.with_config(dataclasses.replace(base, **changes))
        x, j = planner.plan(obs_all, z_all, torch.Generator().manual_seed(1))
        return x[:, 0, 0, family.obs_dim :], j[:, 0]

    ref_a, ref_j = plan(lam=0.0)
    print(f"run {args.run} seed {args.seed}: {len(obs_all)} states; planner {base}")
    print("| setting | mean abs(a0 - a0 at lambda 0) | mean J |")
    print("|---|---|---|")
    print(f"| lambda=0 | 0 | {ref_j.mean():.4f} |")
    settings = [{"lam": 0.5}, {"lam": 1.0}, {"lam": 2.0}, {"guide_scale": 0.0}, {"guide_scale": 2.0, "lam": 0.0}, {"t_stopgrad": 0, "lam": 2.0}]
    settings += [{"guide_scale": sc, "lam": lam} for sc in args.scales for lam in (0.0, 2.0)]
    for changes in settings:
        a, j = plan(**changes)
        label = ", ".join(f"{k}={v:g}" for k, v in changes.items())
        print(f"| {label} | {(a - ref_a).abs().mean():.5f} | {j.mean():.4f} |")


if __name__ == "__main__":
    main()
