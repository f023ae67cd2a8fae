"""Milliseconds per diffusion training step for noise-model shapes of one family, timed side by side.

Builds the noise model of each shape at the family's horizon and transition size, with the preset's
batch and loss, and times full training steps (loss, backward, Adam) on random windows. The shapes are
timed in turns, a round of each at a time, so a load that comes and goes on the machine slows them alike;
the table gives each one's ms per step and its ratio to the first. Usage:

    python bench/training/step_cost.py --env ant-dir --shape 32:1,2,4 --shape 16:1,2,4 --shape 32:1,1,2
    python bench/training/step_cost.py --env cheetah-vel --shape 32:1,2,4 --shape 32:1,2 --batch 64 128

A shape is DIM:MULTS (the U-Net's base width and its per-level multipliers, `--diffusion.dim` and
`--diffusion.dim-mults`); `--transformer WIDTH:DEPTH:HEADS` adds the plan transformer at that size
(`--diffusion.network transformer --diffusion.tf-width W --diffusion.tf-depth D --diffusion.tf-heads H`):

    python bench/training/step_cost.py --env ant-dir --shape 32:1,2,4 --transformer 128:4:4 --transformer 64:4:4

Run it on an idle machine: the numbers are wall time of one process.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch

from metadiffuser.diffusion.process import GaussianDiffusion
from metadiffuser.diffusion.train import build_noise_model, first_state_mask, loss_weights
from metadiffuser.envs import get_family
from metadiffuser.presets import make_config


def parse_shape(text: str) -> tuple[int, tuple[int, ...]]:
    dim, sep, mults = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"shape {text!r}: give DIM:MULTS, e.g. 32:1,2,4")
    return int(dim), tuple(int(m) for m in mults.split(","))


def parse_transformer(text: str) -> tuple[int, int, int]:
    parts = text.split(":")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"transformer {text!r}: give WIDTH:DEPTH:HEADS, e.g. 128:4:4")
    width, depth, heads = (int(p) for p in parts)
    return width, depth, heads


def step_fn(cfg, obs_dim: int, act_dim: int, z_dim: int):
    """One training step of the noise model `cfg` describes, on fixed random windows, and its size."""
    model = build_noise_model(cfg, obs_dim, act_dim, z_dim)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    diffusion = GaussianDiffusion(cfg.n_steps, cfg.schedule, cfg.predict_epsilon)
    mask, weights = first_state_mask(cfg.horizon, obs_dim, act_dim), loss_weights(cfg.horizon, obs_dim, act_dim, cfg.action_weight)
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(cfg.batch_size, cfg.horizon, obs_dim + act_dim, generator=g)
    z, keep = torch.randn(cfg.batch_size, z_dim, generator=g), torch.ones(cfg.batch_size)

    def step() -> None:
        loss = diffusion.loss(model, x0, z, keep, mask, weights, generator=None)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step, sum(p.numel() for p in model.parameters())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="ant-dir")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--shape", type=parse_shape, action="append", default=[], help="U-Net DIM:MULTS (repeat); default: the preset's")
    ap.add_argument("--transformer", type=parse_transformer, action="append", default=[], help="plan transformer WIDTH:DEPTH:HEADS (repeat)")
    ap.add_argument("--batch", type=int, nargs="+", help="batch sizes (default: the preset's)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--steps", type=int, default=8, help="steps per shape per round")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = make_config(args.env, args.preset)
    family = get_family(args.env)
    shapes = args.shape or ([] if args.transformer else [(cfg.diffusion.dim, tuple(cfg.diffusion.dim_mults))])
    networks = [(f"U-Net {d}: {', '.join(map(str, m))}", {"dim": d, "dim_mults": m}) for d, m in shapes]
    networks += [(f"transformer {w} x {n}, {h} heads", {"network": "transformer", "tf_width": w, "tf_depth": n, "tf_heads": h}) for w, n, h in args.transformer]
    batches = args.batch or [cfg.diffusion.batch_size]
    combos = [(name, b) for name, _ in networks for b in batches]
    fns = [step_fn(dataclasses.replace(cfg.diffusion, batch_size=b, **fields), family.obs_dim, family.act_dim, cfg.context.z_dim) for _, fields in networks for b in batches]
    seconds = [0.0] * len(fns)
    for fn, _ in fns:
        fn()  # warm-up
    for _ in range(args.rounds):
        for i, (fn, _) in enumerate(fns):
            t0 = time.perf_counter()
            for _ in range(args.steps):
                fn()
            seconds[i] += time.perf_counter() - t0
    n = args.rounds * args.steps
    print(f"{args.env}: H = {cfg.diffusion.horizon}, transition {family.obs_dim} + {family.act_dim}, torch threads {args.threads}")
    print("| noise model | batch | parameters | ms per step | against the first |")
    print("|---|---|---|---|---|")
    for (name, b), (_, size), s in zip(combos, fns, seconds):
        print(f"| {name} | {b} | {size} | {1000 * s / n:.1f} | {s / seconds[0]:.2f} |")


if __name__ == "__main__":
    main()
