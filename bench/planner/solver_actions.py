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

from metadiffuser.diagnostics import warm_start_pairs
from metadiffuser.methods.registry import open_agent

SOLVERS: dict[str, dict[str, Any]] = {
    "ddpm": dict(solver="ddpm"),
    "ddim eta 1, 10 steps": dict(solver="ddim", sample_steps=10, eta=1.0),
    "ddim eta 0, all K": dict(solver="ddim", eta=0.0),
    "ddim eta 0, 10 steps": dict(solver="ddim", sample_steps=10, eta=0.0),
}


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
    torch.set_num_threads(1)
    run, cfg, family, agent = open_agent(args.run, args.seed)
    unguided = dataclasses.replace(cfg.planner, n_candidates=1, guide_scale=0.0)
    obs, data_act, z = warm_start_pairs(run, family, agent, args.states)

    def a0(opts: dict[str, Any], draw: int) -> np.ndarray:
        """The executed action in env units (the planner's own act), under the solver `opts`."""
        planner = agent.planner.with_config(dataclasses.replace(unguided, **{"sample_steps": None, "eta": 0.0, **opts}))
        return planner.act(obs, z, torch.Generator().manual_seed(1 + draw))

    print(f"run {args.run} seed {args.seed}: {len(obs)} states x {args.draws} draws, K = {agent.planner.diffusion.K}, omega {cfg.planner.omega}, no guide")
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
