"""Memory and time of the trainers' window arrays: windows cut when sampled (`Windows`, what the
library uses) against every window materialised (`Ragged` over `plan_windows` / `context_windows`).

Builds synthetic datasets the size of a real run (default: Meta-World at 50 goals x 16 expert
episodes of 500 steps, 39-D observations, 4-D actions, h = 10, H = 16; context data of three
qualities), then the three window sets a planner's training holds: plan windows (expert), context
windows and window-return windows (every quality). Each mode runs in its own process, so its peak
resident memory is its own.

Usage: python bench/data/window_memory.py [--tasks 50] [--episodes 16] [--steps 500] [--obs 39] [--act 4]
       [--h 10] [--horizon 16] [--qualities 3] [--mode both|lazy|dense]
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time

import numpy as np


def _datasets(args: argparse.Namespace):
    from metadiffuser.data.episodes import Episode, TaskDataset
    from metadiffuser.envs.base import Task

    rng = np.random.default_rng(0)
    T = args.steps
    out = []
    for i in range(args.tasks):
        group = []
        for q in range(args.qualities):
            eps = []
            for _ in range(args.episodes):
                obs = rng.standard_normal((T + 1, args.obs), dtype=np.float32)
                act = rng.uniform(-1, 1, (T, args.act)).astype(np.float32)
                trunc = np.zeros(T, bool)
                trunc[-1] = True
                eps.append(Episode(obs, act, rng.standard_normal(T, dtype=np.float32), np.zeros(T, bool), trunc))
            group.append(TaskDataset(Task("synthetic", i, np.zeros(1)), ("expert", "medium", "random")[q % 3], eps))
        out.append(group)
    return out


def _measure(args: argparse.Namespace) -> None:
    import torch

    from metadiffuser.context.window_reward import return_windows
    from metadiffuser.data.normalizer import Normalizer, TrajectoryNormalizers
    from metadiffuser.data.prepare import Ragged, context_arrays, normalize_plans, normalize_transitions, plan_arrays
    from metadiffuser.data.windows import context_windows, plan_windows

    data = _datasets(args)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    o, a = args.obs, args.act
    norms = TrajectoryNormalizers(Normalizer(np.zeros(o), np.ones(o)), Normalizer(np.zeros(a), np.ones(a)), Normalizer(np.zeros(1), np.ones(1)))
    t0 = time.perf_counter()
    if args.mode == "lazy":
        held = [plan_arrays([g[0] for g in data], norms, args.horizon, o), context_arrays(data, norms, args.h, o, a)[0], return_windows(data, norms, args.horizon, o, a)]
    else:
        plans = Ragged.from_list([normalize_plans(plan_windows(g[0].episodes, args.horizon), norms, o) for g in data])
        wins = Ragged.from_list([normalize_transitions(context_windows(ds.episodes, args.h), norms, o, a) for g in data for ds in g])
        rets = Ragged.from_list([normalize_transitions(context_windows([e for ds in g for e in ds.episodes], args.horizon), norms, o, a)[..., : o + a + 1] for g in data])
        held = [plans, wins, rets]
    build = time.perf_counter() - t0
    gen = torch.Generator().manual_seed(0)
    tasks = torch.randint(0, args.tasks, (64,), generator=gen)
    t0 = time.perf_counter()
    for _ in range(200):
        held[0].sample(tasks, 1, gen)
    sample_ms = (time.perf_counter() - t0) / 200 * 1e3
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    gb = 2**20  # ru_maxrss is in KiB on Linux
    print(f"{args.mode:5s}  data {base / gb:6.2f} GB  peak {peak / gb:6.2f} GB  windows +{(peak - base) / gb:6.2f} GB", end="")
    print(f"  build {build:6.1f} s  plan batch of 64 {sample_ms:6.2f} ms")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name, default in (("tasks", 50), ("episodes", 16), ("steps", 500), ("obs", 39), ("act", 4), ("h", 10), ("horizon", 16), ("qualities", 3)):
        p.add_argument(f"--{name}", type=int, default=default)
    p.add_argument("--mode", choices=("both", "lazy", "dense"), default="both")
    args = p.parse_args()
    if args.mode != "both":
        _measure(args)
        return
    for mode in ("lazy", "dense"):
        argv = [a for a in sys.argv[1:] if a not in ("--mode", "both")]
        subprocess.run([sys.executable, __file__, *argv, "--mode", mode], check=True)


if __name__ == "__main__":
    main()
