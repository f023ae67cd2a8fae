"""Does the learned context key on a part of the observation that does not define the task?

For every test task: the training task nearest (or, as a control, farthest) in the chosen task parameters (the "donor"; for
Meta-World reach --params=-3: is the goal) and the test task's z from its expert data as they are
and with the observation dimensions `--obs-dims` overwritten by the donor's values (its first
observation: for reach's dims 4:7 and 22:25 the resting puck, which the reach reward ignores).
If z then moves onto the donor's z, the encoder identifies a task by those dimensions, a shortcut
that names each training task but misleads on a test task whose value there is unrelated to its goal.
Usage: python bench/context/counterfactual.py RUN_DIR --seeds 0 1 2 --params=-3: --obs-dims 4:7 22:25
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from metadiffuser.data.storage import load_datasets
from metadiffuser.diagnostics import contexts, overwrite, param_slice
from metadiffuser.methods.registry import open_run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--params", default="", help="the task parameters that pick the donor, as a slice (e.g. --params=-3:)")
    ap.add_argument("--obs-dims", nargs="+", required=True, help="observation slices to overwrite (e.g. 4:7 22:25)")
    ap.add_argument("--donor", choices=("nearest", "farthest"), default="nearest",
                    help="farthest: the control; if z follows the overwritten dims it moves onto a task unlike the test task")
    args = ap.parse_args()
    torch.set_num_threads(1)
    dims, obs_dims = param_slice(args.params), [param_slice(d) for d in args.obs_dims]
    for seed in args.seeds:
        run, cfg, family, model, norms = open_run(args.run, seed)
        train, test = family.train_tasks(), family.test_tasks()
        p_train = np.array([np.asarray(t.params)[dims] for t in train])
        d_train, d_test = (load_datasets(run.data, family, tasks, "expert") for tasks in (train, test))
        z_train = contexts(model, norms, cfg, family, d_train)
        pick = np.argmin if args.donor == "nearest" else np.argmax
        donors = [int(pick(np.linalg.norm(p_train - np.asarray(t.params)[dims], axis=1))) for t in test]
        z_as_is = contexts(model, norms, cfg, family, d_test)
        z_swapped = contexts(model, norms, cfg, family, [overwrite(ds, obs_dims, d_train[j]) for ds, j in zip(d_test, donors)])
        between = np.linalg.norm(z_train[:, None] - z_train[None], axis=-1)
        np.fill_diagonal(between, np.inf)
        print(f"seed {seed}: median distance between a training z and its nearest other training z {np.median(between.min(1)):.3f}")
        rows = []
        for i, j in enumerate(donors):
            p_i = np.asarray(test[i].params)[dims]
            before, after = (float(np.linalg.norm(z[i] - z_train[j])) for z in (z_as_is, z_swapped))
            near = [float(np.linalg.norm(p_train[int(np.linalg.norm(z_train - z[i], axis=1).argmin())] - p_i)) for z in (z_as_is, z_swapped)]
            rows.append((before, after, *near))
            print(f"  test {i}: donor train {j:2d}; z distance to the donor {before:.3f} -> {after:.3f}; "
                  f"parameter distance of the nearest-z training task {near[0]:.3f} -> {near[1]:.3f}")
        m = np.mean(rows, axis=0)
        print(f"  mean: z distance to the donor {m[0]:.3f} -> {m[1]:.3f}; nearest-z parameter distance {m[2]:.3f} -> {m[3]:.3f}")


if __name__ == "__main__":
    main()
