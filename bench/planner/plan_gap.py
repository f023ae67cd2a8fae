"""Planned against reached states, with and without the dynamics guide, at the same states.

`metadiffuser visualize` draws the open-loop gap for 4 steps of one episode of task 0; that is a
picture, not a measurement. This records one planned episode per test task with the first lambda
of `--lams` (z from the expert warm-start data, as at meta-test time) and, every `--every` steps
of those episodes, plans from the simulator's state once per lambda with the same noise, then
replays each executed (best) plan's actions open-loop from that state. Paired at identical states,
so that lambda's effect is not mixed with where its own episodes went (a guide that makes a walker
fall would otherwise raise the gap through the states alone). Per lambda it reports:
- the mean squared gap between the planned and the reached states (env units, and normalised units
  so that no dimension dominates) over the H plan steps;
- zeta, the dynamics model's own discrepancy of the plans (what the guide lowers), and P's
  discrepancy on the reached trajectories (the real states under the same actions): how well P
  knows the real dynamics there, which bounds what lowering zeta can do for the real gap;
- the change of the normalised gap against the first lambda, paired per state (+- over tasks);
- the mean |delta a_0| against the first lambda (normalised action units).
Means over the probed states; +- is the standard error over the test tasks (their per-task means).
Usage: python bench/planner/plan_gap.py RUN_DIR [--seed 0] [--lams 0 2] [--every 10] [--max-steps N] [--guide-scale S]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

from metadiffuser.data.prepare import normalize_plans
from metadiffuser.data.storage import load_datasets
from metadiffuser.methods.registry import open_agent
from metadiffuser.runtime import seed_everything
from metadiffuser.visualization.figures import plan_discrepancy, with_lambda
from metadiffuser.visualization.recording import record_episodes, replay_open_loop, unnormalize_plans


def per_task_mean_se(values: np.ndarray, task_of: np.ndarray) -> str:
    """Mean over all probes, and the standard error over the tasks' own means."""
    means = np.asarray([values[task_of == t].mean() for t in np.unique(task_of)])
    se = means.std(ddof=1) / np.sqrt(len(means)) if len(means) > 1 else float("nan")
    return f"{values.mean():.4g} +- {se:.2g}"


def data_zeta(planner, warm, z: torch.Tensor, every: int) -> str:
    """P's discrepancy on H-step windows of each test task's expert warm-start data, with that
    task's z: P's error where it was meant to be accurate, the yardstick for the columns below."""
    horizon = planner.model.horizon
    values, task_of = [], []
    for i, ds in enumerate(warm):
        for ep in ds.episodes:
            for t in range(0, len(ep.actions) - horizon + 1, every):
                values.append(np.concatenate([ep.observations[t : t + horizon], ep.actions[t : t + horizon]], axis=-1))
                task_of.append(i)
    x = torch.from_numpy(normalize_plans(np.stack(values).astype(np.float32), planner.norms, planner.obs_dim))
    return per_task_mean_se(plan_discrepancy(planner, x, z[torch.as_tensor(task_of)]), np.asarray(task_of))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lams", type=float, nargs="+", default=[0.0, 2.0], help="the first one drives the recorded episodes and is the a_0 reference")
    ap.add_argument("--every", type=int, default=10, help="probe the episodes' states every this many steps")
    ap.add_argument("--max-steps", type=int, default=None, help="cut each episode after this many steps")
    ap.add_argument("--guide-scale", type=float, default=None, help="the guide scale for every lambda (default: the run's)")
    ap.add_argument("--first-step", action="store_true", help="also print, per state dimension, how far the plan's s_1 lies from the reached s_1 against the real step s_0 -> s_1")
    args = ap.parse_args()
    run, cfg, family, agent = open_agent(args.run, args.seed)
    if args.guide_scale is not None:
        agent.planner = agent.planner.with_config(dataclasses.replace(agent.planner.cfg, guide_scale=args.guide_scale))
    tasks = family.test_tasks()
    warm = load_datasets(run.data, family, tasks, "expert")
    z = agent.contexts(warm, seed_everything(20_000 + args.seed))
    o = family.obs_dim

    ref = with_lambda(agent.planner, args.lams[0])
    eps = record_episodes(family, tasks, ref, z, seed=321, generator=torch.Generator().manual_seed(args.seed), max_steps=args.max_steps)
    probes = [(i, t) for i, ep in enumerate(eps) for t in range(0, len(ep.plans), args.every)]
    task_of = np.asarray([i for i, _ in probes])
    obs = np.stack([eps[i].states[t] for i, t in probes]).astype(np.float32)
    zp = z[torch.as_tensor(task_of)]
    print(f"run {args.run} seed {args.seed}: {len(tasks)} test tasks, {len(probes)} states (every {args.every} steps of one lambda={args.lams[0]:g} episode per task)")
    print(f"planner {agent.planner.cfg}")
    H = agent.planner.model.horizon
    print(f"P's discrepancy on {H}-step windows of the expert warm-start data: {data_zeta(agent.planner, warm, z, args.every)}")
    cols = ["open-loop gap (env units)", "open-loop gap (normalised)", "model zeta of the plans", "zeta of the reached trajectories"]
    print(f"| lambda | {' | '.join(cols)} | normalised gap minus first's | mean abs delta a_0 vs first |")
    print("|---|---|---|---|---|---|---|")
    a0_ref, norm_ref = None, None
    for lam in args.lams:
        planner = with_lambda(agent.planner, lam)
        _, best = planner.act_and_plan(obs, zp, torch.Generator().manual_seed(1))
        plans = unnormalize_plans(planner, best)
        reached = np.stack([np.concatenate([replay_open_loop(family, eps[i].task, eps[i].env_states[t], p[:, o:]), p[:, o:]], axis=-1) for (i, t), p in zip(probes, plans)])
        xr = torch.from_numpy(normalize_plans(reached.astype(np.float32), planner.norms, o)).to(best.device)
        raw = ((plans[..., :o] - reached[..., :o]) ** 2).mean(axis=(1, 2))
        norm = ((best[..., :o] - xr[..., :o]) ** 2).mean(dim=(1, 2)).cpu().numpy()
        zeta, zeta_real = plan_discrepancy(planner, best, zp), plan_discrepancy(planner, xr, zp)
        a0 = best[:, 0, o:].cpu().numpy()
        a0_ref = a0 if a0_ref is None else a0_ref
        norm_ref = norm if norm_ref is None else norm_ref
        d_a0 = np.abs(a0 - a0_ref).mean(axis=1)
        row = [per_task_mean_se(v, task_of) for v in (raw, norm, zeta, zeta_real, norm - norm_ref)]
        print(f"| {lam:g} | {' | '.join(row)} | {d_a0.mean():.4g} |", flush=True)
        if args.first_step:
            first_step_table(best[..., :o].cpu().numpy(), xr[..., :o].cpu().numpy())


def first_step_table(plan: np.ndarray, reached: np.ndarray) -> None:
    """Per state dimension (normalised units): mean |plan s_1 - reached s_1| beside the real step
    mean |reached s_1 - s_0|. A plan whose s_1 error is many real steps in some dimension jumps away
    from the pinned s_0 there instead of continuing from it."""
    err = np.abs(plan[:, 1] - reached[:, 1]).mean(axis=0)
    step = np.abs(reached[:, 1] - reached[:, 0]).mean(axis=0)
    print("  dim | plan s_1 error | real step | ratio")
    for d in np.argsort(-err / np.maximum(step, 1e-8))[:6]:
        print(f"  {d} | {err[d]:.4f} | {step[d]:.4f} | {err[d] / max(step[d], 1e-8):.1f}")


if __name__ == "__main__":
    main()
