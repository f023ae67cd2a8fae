"""How much does one transition tell the training tasks apart? (CORRO's negatives, with the true simulator)

CORRO's InfoNCE scores an anchor transition (s, a, r, s') against a positive (another transition of
the same task) and negatives (the anchor's own (s, a) with the (r, s') another task would give). Its
encoder can only win where the negatives differ from the anchor by more than it can see past the
positive's different (s, a). This measures both distances in the run's normalised units, with the
ground-truth relabelling (CORRO's `gt` option: the simulator stepped from the anchor's exact state
under every training task), so no learned model's error enters:
- spread: per anchor, the mean distance between its true (r, s') and the (r, s') of the other tasks;
- positive: the mean distance between the anchor and a random transition of the same task;
- check: how closely the anchor's own task, stepped from its state, reproduces the recorded (r, s').
Their ratio is the task signal a per-transition encoder has against what it must ignore.
With --classify STEPS it also trains an MLP (2 x 256) to name the training task of one transition whose
(s, a) is shown under every task (so only the task's (r, s') can tell), on nine tenths of the anchors,
and reports its accuracy on the rest against chance: how much of the task one transition carries for a
learner told the answer, the most a per-transition contrastive encoder could find.
Needs a family whose observation is its full simulator state (qpos, qvel), e.g. hopper-param, walker-param.
Usage: python bench/context/task_signal.py RUN_DIR [--anchors 100] [--seed 0] [--classify 30000]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from metadiffuser.data.prepare import normalize_transitions
from metadiffuser.data.storage import load_datasets
from metadiffuser.data.windows import transitions
from metadiffuser.diagnostics import true_next
from metadiffuser.methods.registry import open_run


def classify(rows: np.ndarray, steps: int, seed: int, report: int = 5000) -> list[tuple[int, float]]:
    """rows [N, T, D]: anchor n's (s, a) with task t's (r, s'). Trains a classifier of t on the rows
    of nine tenths of the anchors; returns (step, held-out accuracy) every `report` steps."""
    torch.manual_seed(seed)
    x = torch.from_numpy(np.ascontiguousarray(rows, dtype=np.float32))
    n, t, d = x.shape
    held = torch.arange(n) % 10 == 0
    train_idx, test_x = torch.nonzero(~held).squeeze(1), x[held].reshape(-1, d)
    test_y = torch.arange(t).repeat(int(held.sum()))
    net = torch.nn.Sequential(torch.nn.Linear(d, 256), torch.nn.ReLU(), torch.nn.Linear(256, 256), torch.nn.ReLU(), torch.nn.Linear(256, t))
    opt, gen, out = torch.optim.Adam(net.parameters(), lr=1e-3), torch.Generator().manual_seed(seed), []
    for step in range(steps + 1):
        if step % report == 0 or step == steps:
            with torch.no_grad():
                out.append((step, float((net(test_x).argmax(-1) == test_y).float().mean())))
        i = train_idx[torch.randint(0, len(train_idx), (256,), generator=gen)]
        j = torch.randint(0, t, (256,), generator=gen)
        loss = torch.nn.functional.cross_entropy(net(x[i, j]), j)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--anchors", type=int, default=100, help="anchor transitions per training task")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--classify", type=int, default=0, help="also train a task classifier of one transition for this many steps")
    args = ap.parse_args()
    run, _, family, _, norms = open_run(args.run, args.seed)
    tasks = family.train_tasks()
    rng = np.random.default_rng(args.seed)
    o, a = family.obs_dim, family.act_dim
    spread, positive, reproduce, pooled = [], [], [], []
    for ti, ds in enumerate(load_datasets(run.data, family, tasks, "expert")):
        tr = np.concatenate([transitions(ep) for ep in ds.episodes])
        idx = rng.choice(len(tr), size=(args.anchors, 2))
        anchor, pos = tr[idx[:, 0]], tr[idx[:, 1]]
        s, act = anchor[:, :o], anchor[:, o : o + a]
        relabelled = np.stack([true_next(family, t, s, act) for t in tasks])  # [tasks, N, 1 + o]
        rows = np.concatenate([np.broadcast_to(anchor[None, :, : o + a], (len(tasks), args.anchors, o + a)), relabelled], -1)
        rows_n = normalize_transitions(rows, norms, o, a)
        own, anchor_n = rows_n[ti], normalize_transitions(anchor, norms, o, a)
        pooled.append(rows_n.transpose(1, 0, 2))  # [N, tasks, D]
        others = np.delete(rows_n, ti, axis=0)
        spread.append(np.linalg.norm(others - own[None], axis=-1).mean())
        reproduce.append(np.linalg.norm(own - anchor_n, axis=-1).mean())
        positive.append(np.linalg.norm(anchor_n - normalize_transitions(pos, norms, o, a), axis=-1).mean())
    sp, po, rp = np.asarray(spread), np.asarray(positive), np.asarray(reproduce)
    print(f"run {args.run}: {len(tasks)} training tasks x {args.anchors} anchors (expert data), normalised units")
    print(f"other tasks' (r, s') from the anchor's (s, a), mean distance to its own: {sp.mean():.4g} (tasks {sp.min():.3g} .. {sp.max():.3g})")
    print(f"anchor to a positive (another transition of its task), mean distance: {po.mean():.4g}")
    print(f"ratio: {sp.mean() / po.mean():.4g}")
    print(f"check: the anchor's own task stepped from its state reproduces its recorded (r, s') to {rp.mean():.3g}")
    if args.classify:
        for step, acc in classify(np.concatenate(pooled), args.classify, args.seed):
            print(f"classifier of the task from one transition, step {step:6d}: held-out accuracy {acc:.3f} (chance {1 / len(tasks):.3f})")


if __name__ == "__main__":
    main()
