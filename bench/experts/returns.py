"""Returns of the shipped experts (the Oracle row), medium and random policies on each MuJoCo
family's test tasks, 200-step episodes, beside the oracle returns the paper reports.

Usage: python bench/experts/returns.py [--envs cheetah-vel cheetah-dir ...] [--episodes 3] [--out FILE.md]
       [--experts-dir DIR]   experts exported elsewhere (`metadiffuser expert export --dest DIR`), not the shipped ones
       [--per-task]          also the expert's mean return on each test task (e.g. Cheetah-Dir's two directions)
       [--tasks train]       on the training tasks instead (whose expert data the learners train on)

The paper's oracles were per-task SAC experts on mujoco-py envs; ours is one
ground-truth-conditioned SAC policy per family on Gymnasium v5 (docs/results/experts.md), so compare
fractions, not digits.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from metadiffuser.data.policies import RandomPolicy
from metadiffuser.envs import get_family
from metadiffuser.evaluation.rollout import run_episodes

# Table 1 of the paper, its Oracle row (reference values, not results of this code)
PAPER_ORACLE = {"cheetah-vel": -32.4, "cheetah-dir": 943.4, "ant-dir": 314.4, "walker-param": 447.2, "hopper-param": 429.6}


def family_returns(env: str, episodes: int, seed: int = 0, experts_dir: Path | None = None, split: str = "test") -> dict:
    family = get_family(env)
    if experts_dir is not None:
        family.use_experts_from(experts_dir)
    test = family.test_tasks() if split == "test" else family.train_tasks()
    E = episodes
    params = np.stack([test[j // E].params for j in range(len(test) * E)])
    rnd = RandomPolicy(family.act_dim)
    rng = np.random.default_rng(seed)
    policies = {
        "expert": lambda obs, idx: family.expert_action(obs, params[idx]),
        "medium": lambda obs, idx: family.medium_action(obs, params[idx]),
        "random": lambda obs, idx: rnd(obs, test[0], rng),
    }
    out = {"env": env, "episodes": len(test) * E}
    for name, pol in policies.items():
        t0 = time.time()
        r = run_episodes(family, test, pol, E, seed=seed)
        out[name], out[f"{name}_std"], out[f"{name}_s"] = float(r.mean()), float(r.std()), time.time() - t0
        out[f"{name}_per_task"] = r.reshape(len(test), E).mean(1).tolist()
    out["tasks"] = [t.params.tolist() for t in test]
    out["info"] = family.expert_info()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", nargs="+", default=list(PAPER_ORACLE))
    ap.add_argument("--episodes", type=int, default=3, help="episodes per test task")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--experts-dir", type=Path, default=None)
    ap.add_argument("--per-task", action="store_true")
    ap.add_argument("--tasks", choices=("test", "train"), default="test", help="which tasks' returns (default: the test tasks, the Oracle row)")
    args = ap.parse_args()
    lines = [
        "| env | expert (Oracle) | medium | random | paper oracle | expert / paper | expert step | medium step |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for env in args.envs:
        r = family_returns(env, args.episodes, experts_dir=args.experts_dir, split=args.tasks)
        p = PAPER_ORACLE.get(env)
        frac = (p / r["expert"] if p < 0 else r["expert"] / p) if p is not None else float("nan")
        lines.append(
            f"| {env} | {r['expert']:.1f} +- {r['expert_std']:.1f} | {r['medium']:.1f} | {r['random']:.1f} | {p} | {frac:.2f} "
            f"| {r['info'].get('expert', {}).get('step')} | {r['info'].get('medium', {}).get('step')} |"
        )
        print(lines[-1], flush=True)
        if args.per_task:
            for params, ret in zip(r["tasks"], r["expert_per_task"]):
                print(f"    task {np.round(params, 3).tolist()}: expert {ret:.1f}", flush=True)
    text = "\n".join(lines) + f"\n\n{args.episodes} episodes per {args.tasks} task, 200 steps, deterministic actors.\n"
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
