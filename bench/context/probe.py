"""How much task information does the learned context carry?

Fits a ridge regression from z to the ground-truth task parameters on the training tasks
(z from their expert data) and reports the error of that probe on the test tasks for each
warm-start quality. Usage: python bench/context/probe.py RUN_DIR [--seed 0] [--context corro_context] [--per-task]
(`--context` picks a TD agent's own encoder: focal_context, corro_context; `--per-task` also prints, per test
task and quality, the probe's error and how far its z lies from the nearest training task's z, against the
training tasks' own nearest-neighbour distances: is one task's context out of the training distribution?).
It also prints the training tasks' z spread against the spread between two draws of windows, and how often a
task's second draw lands nearest its own first: a collapsed encoder has a spread near 0 and chance there.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from metadiffuser.data.storage import load_datasets
from metadiffuser.evaluation.rollout import infer_contexts
from metadiffuser.methods.registry import open_run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--windows", type=int, default=None)
    ap.add_argument("--context", default="context", help="checkpoint name in seed_<s>/ (focal_context, corro_context for the TD agents)")
    ap.add_argument("--per-task", action="store_true", help="per test task: probe error and distance to the nearest training z")
    ap.add_argument("--qualities", nargs="+", default=None, help="warm-start qualities to probe (default: the run's eval.warm_starts)")
    args = ap.parse_args()
    run, cfg, fam, model, norms = open_run(args.run, args.seed, context=args.context)
    n_win = cfg.eval.context_windows if args.windows is None else args.windows
    g = torch.Generator().manual_seed(0)

    def zs(tasks, q, gen=g):
        return infer_contexts(model, load_datasets(run.data, fam, tasks, q), norms, n_win, fam.obs_dim, fam.act_dim, gen).numpy()

    train, test = fam.train_tasks(), fam.test_tasks()
    Z = zs(train, "expert")
    Y = np.stack([t.params for t in train])
    Zb = np.concatenate([Z, np.ones((len(Z), 1))], 1)
    W = np.linalg.solve(Zb.T @ Zb + 1e-3 * np.eye(Zb.shape[1]), Zb.T @ Y)
    Yt = np.stack([t.params for t in test])

    def bias(M):
        return np.concatenate([M, np.ones((len(M), 1))], 1)

    def fit(M):
        return np.linalg.solve(bias(M).T @ bias(M) + 1e-3 * np.eye(M.shape[1] + 1), bias(M).T @ Y)

    print(f"probe fit on train-task expert z: train rmse {np.sqrt(((Zb @ W - Y) ** 2).mean()):.4f}")
    # Where the task has more parameters than a linear probe can fit from the training tasks (Hopper, Walker),
    # ask instead whether z is one point (collapse) and whether fresh windows of a task land nearest its own z.
    Z2 = zs(train, "expert", torch.Generator().manual_seed(1))  # its own draws: the probe's numbers below stay as before
    spread = np.sqrt(((Z - Z.mean(0)) ** 2).sum(1).mean())
    redraw = np.sqrt(((Z2 - Z) ** 2).sum(1).mean())
    own = (np.linalg.norm(Z2[:, None] - Z[None], axis=-1).argmin(1) == np.arange(len(Z))).mean()
    print(f"train-task expert z: spread {spread:.4g} (rms distance from their mean), {redraw:.4g} between two draws of windows; "
          f"a redraw lands nearest its own task {own:.2f} (chance {1 / len(Z):.2f})")
    d_train = np.linalg.norm(Z[:, None] - Z[None], axis=-1) + np.diag(np.full(len(Z), np.inf))
    if args.per_task:
        print(f"training tasks' nearest-neighbour z distance: median {np.median(d_train.min(1)):.3f}, max {d_train.min(1).max():.3f}")
    for q in args.qualities or cfg.eval.warm_starts:
        Zt = zs(test, q)
        err = np.linalg.norm(bias(Zt) @ W - Yt, axis=1)
        Wq = fit(zs(train, q))  # the same quality on the train tasks: is the information there at all?
        err_q = np.linalg.norm(bias(Zt) @ Wq - Yt, axis=1)
        print(f"test {q:>6}: param error {err.mean():.4f} (expert-fit probe), {err_q.mean():.4f} (probe fit on {q} z)")
        if args.per_task:
            d = np.linalg.norm(Zt[:, None] - Z[None], axis=-1)  # [test, train]
            near_p = np.linalg.norm(Yt[:, None] - Y[None], axis=-1).argmin(1)  # nearest training task in true parameters
            cells = [f"{i}: err {e:.3f} nn {d[i].min():.3f} (train {d[i].argmin()}; by parameters {near_p[i]})" for i, e in enumerate(err)]
            print("   " + "; ".join(cells))


if __name__ == "__main__":
    main()
