"""How far is each planner's executed action from the noise-free expert's? (MetaDiffuser against CVAE-Planner.)

The expert data carry exploration noise (Cheetah-Vel: N(0, 0.1^2) on every action). A generator that
reproduces the data's action distribution puts that noise back into what it executes; one that regresses
to the mean (a Gaussian decoder trained by squared error) executes something closer to the noise-free
expert, the Oracle. This measures which each run does: from states of the test tasks' expert warm-start
data (z from that data, as at meta-test time), each run's planner, with the settings it is evaluated
with, gives its executed action a_0 --draws times (different noise); against the family's noise-free
expert action a* in the same state it prints the mean |a_0 - a*|, the spread of a_0 over the draws
(std per state and dimension, averaged) and the same error for the data's own action. A diffusion
planner is measured again (--variants) without each piece that moves a_0 off the model's conditional samples
(the dual guide, classifier-free guidance's extrapolation omega > 1, the choice among candidates), to
say which of them puts the error there.

Usage: python bench/planner/action_noise.py RUN_DIR [RUN_DIR ...] [--seed 0] [--states 16] [--draws 4]
       [--snapshots 5000 10000 0] [--variants]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

from metadiffuser.diagnostics import warm_start_pairs
from metadiffuser.methods.registry import method_name, open_agent


def task_params(family, per_task: int) -> np.ndarray:
    """[T * per_task, p]: each row's test-task parameters, in warm_start_pairs' order."""
    return np.repeat(np.stack([t.params for t in family.test_tasks()]), per_task, axis=0)


VARIANTS: dict[str, dict] = {
    "no dual guide": dict(guide_scale=0.0),
    "omega 1": dict(omega=1.0),
    "1 candidate": dict(n_candidates=1),
    "none of the three": dict(guide_scale=0.0, omega=1.0, n_candidates=1),
}


def row(label: str, a: np.ndarray, expert: np.ndarray, spread: float | None) -> str:
    """One Markdown row: mean |a - a*| over states and dimensions, its RMS, and the draws' spread."""
    err = a - expert
    s = "-" if spread is None else f"{spread:.3f}"
    return f"| {label} | {np.abs(err).mean():.3f} | {np.sqrt((err**2).mean()):.3f} | {s} |"


def measure(name: str, cfg, agent, obs: np.ndarray, z: torch.Tensor, expert: np.ndarray, n_draws: int, variants: bool) -> None:
    """The rows of one trained planner: a_0 over `n_draws` noise draws under each setting."""
    settings = {"as evaluated": {}, **(VARIANTS if variants and cfg.diffusion.generator == "diffusion" else {})}
    for label, opts in settings.items():
        planner = agent.planner.with_config(dataclasses.replace(cfg.planner, **opts))
        draws = np.stack([planner.act(obs, z, torch.Generator().manual_seed(1 + d)) for d in range(n_draws)])
        print(row(f"{name}, {label}", draws.reshape(-1, draws.shape[-1]), np.tile(expert, (n_draws, 1)), float(draws.std(0).mean())))
        print(row(f"{name}, {label}: mean of the draws", draws.mean(0), expert, None))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--states", type=int, default=16, help="states per test task")
    ap.add_argument("--draws", type=int, default=4, help="noise draws per planner")
    ap.add_argument("--snapshots", type=int, nargs="+", default=[0], help="training steps of the snapshots to measure (0: the finished model)")
    ap.add_argument("--variants", action="store_true", help="also measure a diffusion planner without its guide, omega > 1, candidate choice")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print("| a_0 from | mean abs error to the noise-free expert | RMS error | spread over draws (std) |")
    print("|---|---|---|---|")
    for n, path in enumerate(args.runs):
        # the states and z once per run: a snapshot is the plan generator's, the context model is the same
        run, cfg, family, agent = open_agent(path, args.seed)
        obs, data_act, z = warm_start_pairs(run, family, agent, args.states)
        expert = family.expert_action(obs, task_params(family, args.states))
        if n == 0:
            print(row("the expert data's action", data_act, expert, None))
        for step in args.snapshots:
            _, cfg_s, _, agent_s = open_agent(path, args.seed, step) if step else (run, cfg, family, agent)
            name = f"{method_name(cfg_s)} ({path.name}, seed {args.seed}{f', step {step}' if step else ''})"
            measure(name, cfg_s, agent_s, obs, z, expert, args.draws, args.variants)


if __name__ == "__main__":
    main()
