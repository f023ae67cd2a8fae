"""Does CORRO's encoder still collapse when its negatives are exact? (CORRO's `gt` relabelling)

Our CORRO relabels negatives with a learned model M(s, a, task) -> (r, s'); on Hopper-Param and
Walker-Param its InfoNCE starts above chance (4.2 / 4.6 against log(1 + n) = 2.83) and falls to
chance by step 50: the encoder maps every transition to one point. This trains the same
encoder (the run's CORRO settings: width, z size, lr, temperature, negatives, batch) on the same
normalised training transitions, by InfoNCE alone, with negatives from the simulator instead:
a pool of anchors per training task, each (s, a) stepped from its exact state under every
training task (`metadiffuser.diagnostics.true_next`). It prints the loss against chance and the
spread of the training tasks' mean embeddings (0 = collapsed), so the two relabellings can be
compared step for step. Needs a family whose observation is its full simulator state.
Usage: python bench/context/corro_gt.py RUN_DIR [--steps 300] [--pool 200] [--seed 0]
  (RUN_DIR: an experiment's corro arm, e.g. runs/experiments/hopper-param-cpu/corro)
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import torch

from metadiffuser.context.corro import CorroEncoder, info_nce
from metadiffuser.data.prepare import normalize_transitions
from metadiffuser.diagnostics import task_transitions, true_next
from metadiffuser.methods.registry import open_run


def relabel_pool(family, tasks, trs: list[np.ndarray], pool: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """anchors [T, pool, D] (raw rows) and relabels [T, pool, T, 1 + obs] ((r, s') under every task)."""
    o, a = family.obs_dim, family.act_dim
    anchors = np.stack([tr[rng.choice(len(tr), pool, replace=False)] for tr in trs])
    flat = anchors.reshape(-1, anchors.shape[-1])
    out = np.stack([true_next(family, t, flat[:, :o], flat[:, o : o + a]) for t in tasks], 1)  # [T*pool, T, 1+o]
    return anchors, out.reshape(len(tasks), pool, len(tasks), -1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--pool", type=int, default=200, help="anchors per training task, each relabelled under every task")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--every", type=int, default=25, help="print every this many steps")
    args = ap.parse_args()
    torch.set_num_threads(1)
    run, cfg, family, _, norms = open_run(args.run, args.seed, context="corro_context")
    c = cfg.context
    tasks = family.train_tasks()
    T, o, a = len(tasks), family.obs_dim, family.act_dim
    rng, gen = np.random.default_rng(args.seed), torch.Generator().manual_seed(args.seed)
    trs = task_transitions(run, family, tasks, c.train_qualities)
    t0 = time.time()
    anchors, relabels = relabel_pool(family, tasks, trs, args.pool, rng)
    own = relabels[np.arange(T)[:, None], np.arange(args.pool)[None], np.arange(T)[:, None]]  # [T, pool, 1+o]
    check = np.abs(own - anchors[..., o + a :]).max()
    print(f"{T} tasks x {args.pool} anchors relabelled under {T} tasks in {time.time() - t0:.0f} s; own task reproduces the recorded (r, s') to {check:.2g}")

    def norm(rows: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(normalize_transitions(rows, norms, o, a))

    anchors_n = norm(anchors)  # [T, pool, D]
    sa = np.broadcast_to(anchors[:, :, None, : o + a], (T, args.pool, T, o + a))
    negatives_n = norm(np.concatenate([sa, relabels], -1))  # [T, pool, T, D]: anchor (s, a) under each task
    trs_n = [norm(tr) for tr in trs]
    enc = CorroEncoder(anchors.shape[-1], c.h, c.z_dim, c.enc_hidden)
    opt = torch.optim.Adam(enc.parameters(), lr=c.lr)
    B, n = c.batch_tasks, c.corro_negatives
    print(f"InfoNCE, {n} negatives per anchor: chance = log {n + 1} = {math.log(n + 1):.4f}; batch {B}, lr {c.lr}, temperature {c.corro_temperature}")
    for step in range(args.steps + 1):
        task = torch.randint(0, T, (B,), generator=gen)
        slot = torch.randint(0, args.pool, (B,), generator=gen)
        pos = torch.stack([trs_n[t][torch.randint(0, len(trs_n[t]), (1,), generator=gen)[0]] for t in task.tolist()])
        others = (task[:, None] + torch.randint(1, T, (B, n), generator=gen)) % T
        neg = negatives_n[task[:, None], slot[:, None], others]  # [B, n, D]
        loss = info_nce(enc.embed(anchors_n[task, slot]), enc.embed(pos), enc.embed(neg), c.corro_temperature)
        if step % args.every == 0 or step == args.steps:
            with torch.no_grad():
                means = torch.stack([enc.embed(anchors_n[t]).mean(0) for t in range(T)])
                spread = (means - means.mean(0)).norm(dim=-1).mean()
            print(f"step {step:5d}  nce {loss.item():.4f}  task-mean embedding spread {spread.item():.3g}")
        if step < args.steps:
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()


if __name__ == "__main__":
    main()
