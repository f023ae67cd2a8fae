"""MLP reward model vs the paper's U-Net-half window-return model, on held-out test tasks.

Both predict the return J of H-step windows (sum of normalised rewards) given z; the MLP as
sum_t R(s_t, a_t, z) (the library's model, trained jointly with the encoder: loaded from the
run), the U-Net half trained here on the same train-task windows with z from the same frozen
encoder, for the same number of steps as the context pretraining. Test windows come from all
data qualities of the test tasks, z from their expert warm-start data.

Usage: python bench/planner/reward_arch.py RUN_DIR [--seed 0] [--steps N]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from metadiffuser.context.window_reward import WindowReturnModel, return_windows
from metadiffuser.data.storage import load_datasets
from metadiffuser.evaluation.rollout import infer_contexts
from metadiffuser.methods.registry import open_run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=None)
    args = ap.parse_args()
    run, cfg, fam, ctx, norms = open_run(args.run, args.seed)
    o, a, H = fam.obs_dim, fam.act_dim, cfg.diffusion.horizon
    g = torch.Generator().manual_seed(args.seed)
    quals = ("expert", "medium", "random")
    train, test = fam.train_tasks(), fam.test_tasks()
    z_train = infer_contexts(ctx, load_datasets(run.data, fam, train, "expert"), norms, cfg.eval.context_windows, o, a, g)
    z_test = infer_contexts(ctx, load_datasets(run.data, fam, test, "expert"), norms, cfg.eval.context_windows, o, a, g)
    # per task: H-step windows [M, H, o + a + 1], the row's normalised reward last (the planner's training data)
    tr = return_windows([[d for q in quals for d in load_datasets(run.data, fam, [t], q)] for t in train], norms, H, o, a)
    te = return_windows([[d for q in quals for d in load_datasets(run.data, fam, [t], q)] for t in test], norms, H, o, a)

    def mlp_J(x, z):
        zz = z[:, None].expand(-1, H, -1)
        return ctx.reward(x[..., :o], x[..., o:], zz).sum(1)

    model = WindowReturnModel(H, o + a, cfg.context.z_dim, dim=cfg.diffusion.dim, dim_mults=tuple(cfg.diffusion.dim_mults))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.context.lr)
    steps = args.steps or cfg.context.steps
    t0 = time.time()
    B, M = cfg.context.batch_tasks, cfg.context.targets_per_task
    for _ in range(steps):
        idx = torch.randint(0, tr.n_tasks, (B,), generator=g)
        batch = tr.sample(idx, M, g).reshape(B * M, H, o + a + 1)
        x, J = batch[..., :-1], batch[..., -1].sum(-1)
        z = z_train[idx].repeat_interleave(M, dim=0)
        loss = (model(x, z) - J).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    secs = time.time() - t0
    with torch.no_grad():
        rows = []
        for name, fn in (("MLP R, summed (library default)", mlp_J), ("U-Net half, window return (appendix H)", model)):
            groups = [te.group(i) for i in range(te.n_tasks)]
            err = [((fn(w[..., :-1], z_test[i].expand(len(w), -1)) - w[..., -1].sum(-1)) ** 2).mean().item() for i, w in enumerate(groups)]
            rmse_raw = np.sqrt(np.mean(err)) * float(norms.rew.std[0])
            rows.append(f"| {name} | {sum(p.numel() for p in (ctx.reward if fn is mlp_J else model).parameters())} | {rmse_raw:.4f} |")
    print(f"H = {H}; test-task windows of all qualities; z from expert warm-start data; U-Net half trained {steps} steps in {secs:.0f}s")
    print("| reward model | parameters | RMSE of window return on test tasks (env reward units) |")
    print("|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
