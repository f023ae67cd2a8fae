"""Does the learned context place each test task near the training tasks it resembles?

For every test task of a finished run: the training task whose z (from its expert data, as
`evaluate` infers a test task's z from its warm-start data) is nearest to the test task's z, how far
that training task's parameters are from the test task's, and the same for the training task that is
nearest in parameters. A test task whose nearest z belongs to a distant task is one the planner is
steered to the wrong place on (bench/context/goal_probe.py --z then tests that z directly).
Usage: python bench/context/neighbours.py RUN_DIR --seeds 0 1 2 [--dims=-3:]   (Meta-World: -3: = the target position)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from metadiffuser.data.storage import load_datasets
from metadiffuser.diagnostics import contexts, param_slice
from metadiffuser.methods.registry import open_run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--dims", default="", help="the task parameters to measure distance on, as a slice (e.g. --dims=-3:)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    dims = param_slice(args.dims)
    for seed in args.seeds:
        run, cfg, family, model, norms = open_run(args.run, seed)
        train, test = family.train_tasks(), family.test_tasks()
        p_train = np.array([np.asarray(t.params)[dims] for t in train])
        p_test = np.array([np.asarray(t.params)[dims] for t in test])
        z_train, z_test = (contexts(model, norms, cfg, family, load_datasets(run.data, family, tasks, "expert")) for tasks in (train, test))
        dz = np.linalg.norm(z_test[:, None] - z_train[None], axis=-1)
        between = np.linalg.norm(z_train[:, None] - z_train[None], axis=-1)
        np.fill_diagonal(between, np.inf)
        print(f"seed {seed}: median distance between a training z and its nearest other training z {np.median(between.min(1)):.3f}")
        via_z, best = [], []
        for i in range(len(test)):
            dp = np.linalg.norm(p_train - p_test[i], axis=1)
            j, k = int(dz[i].argmin()), int(dp.argmin())
            via_z.append(dp[j])
            best.append(dp[k])
            print(f"  test {i}: nearest z = train {j:2d} (z distance {dz[i, j]:.3f}, parameter distance {dp[j]:.3f}); "
                  f"nearest parameters = train {k:2d} (parameter distance {dp[k]:.3f}, z distance {dz[i, k]:.3f})")
        print(f"  parameter distance to the nearest-z training task: mean {np.mean(via_z):.3f}, max {np.max(via_z):.3f} "
              f"(to the nearest training task: mean {np.mean(best):.3f})")


if __name__ == "__main__":
    main()
