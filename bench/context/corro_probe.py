"""Does a contrastive (CORRO) task encoder carry the task? Train it alone, probe it linearly.

Trains a per-transition encoder on a run's training-task data by CORRO's InfoNCE alone (or FOCAL's
distance metric, for reference) and measures what its task means hold: a ridge probe from each
training task's mean embedding to the task's true parameters, leave one task out (against
guessing the other tasks' mean), the same probe fit on all training tasks applied to the test
tasks' expert warm-start data, and the between-task spread of the means over the within-task
spread of the embeddings (0: collapsed to one z). Only the run's collected data is needed.

The variants are CORRO's choices and ours:
  --relabel task-model  (ours) M(s, a, task) -> (r, s'), one embedding per training task;
            cvae        (CORRO's default) a conditional VAE of (r, s') given (s, a) over the
                        pooled data, sampled from its prior;
            gt          the simulator's own (r, s') under another task: Point-Robot's closed form, or,
                        where the observation is the full simulator state (Hopper-, Walker-Param),
                        each (s, a) of a pool (--gt-pool rows per task) stepped under every training
                        task once before training (CORRO's `gt`).
  --anchor  real        (CORRO) anchor and positive are recorded transitions of the task;
            relabelled  anchor and positive are relabelled under the task too;
            pooled      anchor and positive are (s, a) of any training task relabelled under the
                        task, so the reward's level no longer tells the anchor's task from the
                        negatives' (each task's own expert earns the high rewards).
  --qualities           which data the encoder learns from (CORRO: every quality in the replay buffers).
  --input   transition  (CORRO) the encoder embeds (s, a, r, s');
            delta       (s, a, r, s' - s), the change scaled to unit spread per dimension: on a
                        dynamics-varying family the task lives in a few percent of s', drowned by s;
            residual    (s, a, r, s' - P(s, a)), P a dynamics model of the pooled training tasks,
                        scaled the same way: what this task's dynamics add to the average task's;
            residual-only (r, s' - P(s, a)) without (s, a).

Usage: python bench/context/corro_probe.py RUN_DIR [--steps 3000] [--relabel cvae] [--anchor real]
       [--qualities expert medium random] [--temperature 0.1] [--negatives 16] [--csv FILE]
(RUN_DIR: any run with collected data, e.g. after `metadiffuser collect --out runs/corro/point-robot`).
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

import numpy as np
import torch

from metadiffuser.context.corro import CorroEncoder, PooledCVAE, RelabelModel, info_nce
from metadiffuser.context.focal import FocalEncoder, distance_metric_loss
from metadiffuser.data.prepare import fit_normalizers, normalize_transitions
from metadiffuser.data.storage import load_datasets
from metadiffuser.diagnostics import task_transitions, true_next
from metadiffuser.envs.point_robot import MAX_STEP, point_robot_reward
from metadiffuser.runs import RunDir, family_of, load_config


class Relabeller:
    """(r, s') of normalised (s, a) under other training tasks (or a prior sample), normalised."""

    def __init__(self, kind: str, rows: torch.Tensor, task_of: torch.Tensor, family, tasks, norms, steps: int, gen: torch.Generator):
        self.kind, self.o, self.a, self.rows = kind, family.obs_dim, family.act_dim, rows
        self.norms, self.goals = norms, np.stack([t.params for t in tasks])
        self.model: RelabelModel | PooledCVAE | None = None
        self.table: torch.Tensor | None = None
        if kind == "gt":
            if family.name != "point-robot":
                self.table = self._simulate(family, tasks)
            return
        model = RelabelModel(self.o, self.a, len(tasks)) if kind == "task-model" else PooledCVAE(self.o, self.a)
        lr = 1e-3 if kind == "task-model" else 3e-4
        opt = torch.optim.Adam(model.parameters(), lr=lr)
        s, a, r, s2 = self.split(rows)
        for _ in range(steps):
            i = torch.randint(0, len(rows), (256 if kind == "task-model" else 128,), generator=gen)
            loss = model.loss(s[i], a[i], r[i], s2[i], task_of[i]) if isinstance(model, RelabelModel) else model.loss(s[i], a[i], r[i], s2[i], gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        self.model, self.final_loss = model.eval(), float(loss.detach())

    def _simulate(self, family, tasks) -> torch.Tensor:
        """[N, T, D] normalised: every pooled row's (s, a) with the (r, s') of each training task,
        stepped from its exact state; the own task's entry must reproduce the recorded row."""
        o, a = self.o, self.a
        raw = np.concatenate([self.norms.obs.unnormalize(self.rows[:, :o].numpy()), self.norms.act.unnormalize(self.rows[:, o : o + a].numpy())], -1)
        out = np.stack([true_next(family, t, raw[:, :o], raw[:, o:]) for t in tasks], 1)  # [N, T, 1 + o]
        rows = np.concatenate([np.broadcast_to(raw[:, None], (len(raw), len(tasks), o + a)), out], -1)
        return torch.from_numpy(normalize_transitions(rows, self.norms, o, a))

    def split(self, tr: torch.Tensor):
        o, a = self.o, self.a
        return tr[..., :o], tr[..., o : o + a], tr[..., o + a], tr[..., o + a + 1 :]

    @torch.no_grad()
    def __call__(self, idx: torch.Tensor, task: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """The rows `idx` [...] of the pool, (s, a) kept, under `task` [...] -> rows [..., D] normalised."""
        if self.table is not None:
            return self.table[idx, task]
        s, a = self.rows[idx][..., : self.o], self.rows[idx][..., self.o : self.o + self.a]
        if self.kind == "gt":
            raw_s, raw_a = self.norms.obs.unnormalize(s.numpy()), self.norms.act.unnormalize(a.numpy())
            s2 = raw_s + MAX_STEP * np.clip(raw_a, -1.0, 1.0)
            r = point_robot_reward(s2, self.goals[task.numpy()])
            raw = np.concatenate([raw_s, raw_a, r[..., None], s2], -1).astype(np.float32)
            return torch.from_numpy(normalize_transitions(raw, self.norms, self.o, self.a))
        if isinstance(self.model, RelabelModel):
            r, s2 = self.model(s, a, task)
        else:  # one prior latent per set of transitions (dim -2 of a [B, n, m, dim] batch): one task for the set
            assert isinstance(self.model, PooledCVAE)
            r, s2 = self.model.sample(s, a, gen, per_set=s.dim() == 4)
        return torch.cat([s, a, r[..., None], s2], -1)


def _features(kind: str, flat: torch.Tensor, o: int, a: int, steps: int, gen: torch.Generator):
    """What the encoder embeds of normalised rows [..., D] (see --input): s' measured from s
    (delta) or from a pooled dynamics model's P(s, a) (residual: one RelabelModel task for all
    training tasks' rows, fit for `steps` steps), scaled to unit spread per dimension; with
    `-only`, without (s, a)."""
    if kind == "transition":
        return lambda x: x
    if kind == "delta":
        base = lambda x: x[..., :o]  # noqa: E731
    else:
        model = RelabelModel(o, a, 1)
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        for _ in range(steps):
            i = torch.randint(0, len(flat), (256,), generator=gen)
            s, act, r, s2 = flat[i, :o], flat[i, o : o + a], flat[i, o + a], flat[i, o + a + 1 :]
            loss = model.loss(s, act, r, s2, torch.zeros(len(i), dtype=torch.long))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        model.eval()

        @torch.no_grad()
        def base(x: torch.Tensor) -> torch.Tensor:
            return model(x[..., :o], x[..., o : o + a], torch.zeros(x.shape[:-1], dtype=torch.long))[1]

    scale = 1.0 / (flat[:, o + a + 1 :] - base(flat)).std(0).clamp_min(1e-6)
    keep = slice(o + a, o + a + 1) if kind.endswith("-only") else slice(0, o + a + 1)
    return lambda x: torch.cat([x[..., keep], (x[..., o + a + 1 :] - base(x)) * scale], -1)


def centered(enc: CorroEncoder, momentum: float = 0.01):
    """The encoder's embedding with a running mean of its raw outputs taken off before the L2
    normalisation (updated while training, frozen after): mapping every transition to one point then
    no longer ends the loss's descent, since what is left after the mean is scaled to unit length."""
    center = torch.zeros(enc.z_dim)

    def embed(x: torch.Tensor) -> torch.Tensor:
        f = enc.net(x)
        if enc.training:
            with torch.no_grad():
                center.mul_(1 - momentum).add_(momentum * f.reshape(-1, enc.z_dim).mean(0))
        return torch.nn.functional.normalize(f - center, dim=-1)

    return embed


RIDGE_LAM = 1e-3  # the probes' ridge penalty unless --ridge-lam says otherwise


def ridge(Z: np.ndarray, Y: np.ndarray, lam: float = RIDGE_LAM) -> np.ndarray:
    Zb = np.concatenate([Z, np.ones((len(Z), 1))], 1)
    return np.linalg.solve(Zb.T @ Zb + lam * np.eye(Zb.shape[1]), Zb.T @ Y)


def predict(W: np.ndarray, Z: np.ndarray) -> np.ndarray:
    return np.concatenate([Z, np.ones((len(Z), 1))], 1) @ W


def probe(embed, train_rows: list[torch.Tensor], test_rows: list[torch.Tensor], Y: np.ndarray, Yt: np.ndarray, window: int, rng, lam: float = RIDGE_LAM) -> dict[str, float]:
    """Probes of the mean embedding: over all of a task's rows, leave one training task out (with
    its baseline: the other tasks' mean), and the same fit applied to the test tasks; over windows
    of `window` rows (as a context sees them), fit on the training tasks' windows and applied to
    the test tasks' (with its baseline, the training tasks' mean); and the spread of the task
    means over the within-task spread of single embeddings (0: collapsed)."""
    with torch.no_grad():
        E, Et = [embed(r) for r in train_rows], [embed(r) for r in test_rows]
    Z, Zt = torch.stack([e.mean(0) for e in E]).numpy(), torch.stack([e.mean(0) for e in Et]).numpy()
    within = float(np.mean([e.std(0).norm().item() for e in E]))
    loo, guess = [], []
    for i in range(len(Z) if len(Z) > 2 else 0):
        keep = np.arange(len(Z)) != i
        loo.append(np.linalg.norm(predict(ridge(Z[keep], Y[keep], lam), Z[i : i + 1])[0] - Y[i]))
        guess.append(np.linalg.norm(Y[keep].mean(0) - Y[i]))

    def windows(es: list[torch.Tensor], ys: np.ndarray, n: int = 50) -> tuple[np.ndarray, np.ndarray]:
        zs = [e[rng.choice(len(e), (n, window))].mean(1).numpy() for e in es]
        return np.concatenate(zs), np.repeat(ys, n, axis=0)

    Zw, Yw = windows(E, Y)
    Ztw, Ytw = windows(Et, Yt)
    # which training task a window comes from: nearest task mean (cosine), the means from the other
    # half of each task's rows (a measure that needs no linear map from z to the parameters)
    halves = [(e[: len(e) // 2], e[len(e) // 2 :]) for e in E]
    centres = torch.nn.functional.normalize(torch.stack([h[0].mean(0) for h in halves]), dim=-1)
    hits = [(torch.nn.functional.normalize(h[1][rng.choice(len(h[1]), (50, window))].mean(1), dim=-1) @ centres.T).argmax(-1) == i for i, h in enumerate(halves)]
    return {
        "loo_error": float(np.mean(loo)) if loo else float("nan"),
        "guess_error": float(np.mean(guess)) if guess else float("nan"),
        "test_error": float(np.linalg.norm(predict(ridge(Z, Y, lam), Zt) - Yt, axis=1).mean()),
        "window_error": float(np.linalg.norm(predict(ridge(Zw, Yw, lam), Ztw) - Ytw, axis=1).mean()),
        "window_guess": float(np.linalg.norm(Y.mean(0) - Ytw, axis=1).mean()),
        "spread_ratio": float(np.linalg.norm(Z - Z.mean(0), axis=1).mean()) / max(within, 1e-12),
        "window_task_acc": float(torch.cat(hits).float().mean()),
        "window_task_chance": 1.0 / len(E),
    }


COLUMN_DEFAULTS = {"input": "transition", "center": "False", "negatives_of": "anchor", "ridge_lam": str(RIDGE_LAM)}  # columns added later, as the rows before them ran


def _cell(column: str, value: str | None) -> str:
    if not value or value == "nan":
        return "-"
    if column.endswith(("error", "guess", "ratio", "loss", "acc")):  # small errors keep two significant digits
        v = float(value)
        return f"{v:.2g}" if 0 < abs(v) < 0.01 else f"{v:.3f}"
    return f"{float(value):.0f}" if column == "seconds" else value


def markdown(path: Path) -> str:
    """The rows of a --csv file as the Markdown table the docs publish."""
    with path.open() as f:
        rows = list(csv.DictReader(f))
    cols = ["env", "method", "relabel", "anchor", "set_size", "input", "qualities", "steps", "other", "seed"]
    cols += ["loo_error", "guess_error", "test_error", "window_error", "window_guess", "spread_ratio", "window_task_acc", "final_loss", "seconds"]
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    usual = {"temperature": 0.1, "negatives": 16, "lr": 3e-4, "hidden": 128, "z_dim": 64, "ridge_lam": RIDGE_LAM}  # the defaults at our run settings
    for r in rows:
        r = {**COLUMN_DEFAULTS, **{k: v for k, v in r.items() if v}}
        other = [f"{k} {r[k]}" for k, v in usual.items() if r.get(k) and float(r[k]) != v] + (["centered"] if r["center"] == "True" else [])
        other += ["negatives of the positive"] if r["negatives_of"] == "positive" else []
        r["other"] = ", ".join(other) or "-"
        cells = [r.get(c, "") for c in cols]
        out.append("| " + " | ".join(_cell(c, v) for c, v in zip(cols, cells)) + " |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path, nargs="?", help="run directory with collected data")
    ap.add_argument("--table", type=Path, default=None, help="print the Markdown table of a --csv file and exit")
    ap.add_argument("--method", choices=("corro", "focal"), default="corro")
    ap.add_argument("--relabel", choices=("task-model", "cvae", "gt"), default="cvae")
    ap.add_argument("--anchor", choices=("real", "relabelled", "pooled"), default="real")
    ap.add_argument("--qualities", nargs="+", default=None, help="data the encoder learns from (default: the run's context.train_qualities)")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--relabel-steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--negatives", type=int, default=16)
    ap.add_argument("--set-size", type=int, default=1, help="transitions per anchor / positive / negative, their embeddings averaged (CORRO: 1)")
    ap.add_argument("--temperature", type=float, default=0.1)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--hidden", type=int, default=None, help="encoder width (default: the run's context.enc_hidden)")
    ap.add_argument("--z-dim", type=int, default=None, help="embedding size (default: the run's context.z_dim)")
    ap.add_argument("--input", choices=("transition", "delta", "residual", "residual-only"), default="transition", help="what the encoder embeds of a transition")
    ap.add_argument("--gt-pool", type=int, default=300, help="--relabel gt on a simulator: rows per training task, each stepped under every task")
    ap.add_argument("--negatives-of", choices=("anchor", "positive"), default="anchor", help="whose (s, a) the negatives relabel (CORRO: the anchor's)")
    ap.add_argument("--center", action="store_true", help="take a running mean off the embeddings before the L2 normalisation")
    ap.add_argument("--probe-rows", type=int, default=2000, help="transitions per task the probe averages")
    ap.add_argument("--probe-window", type=int, default=8, help="transitions per window of the window probe")
    ap.add_argument("--ridge-lam", type=float, default=RIDGE_LAM, help="the probes' ridge penalty (with two training tasks it sets the test error of unit-sphere embeddings)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--csv", type=Path, default=None, help="append one row of settings and results here")
    args = ap.parse_args()
    if args.table is not None:
        print(markdown(args.table))
        return
    if args.run is None:
        ap.error("give a run directory (or --table CSV)")
    if args.anchor != "real" and args.relabel == "cvae":
        ap.error("--anchor relabelled / pooled relabels under the anchor's task: use --relabel task-model or gt (a CVAE sample has no task)")
    torch.set_num_threads(1)
    t0 = time.time()
    run = RunDir(args.run)
    cfg = load_config(run)
    family = family_of(cfg)
    qualities = tuple(args.qualities or cfg.context.train_qualities)
    train, test = family.train_tasks(), family.test_tasks()
    gen, rng = torch.Generator().manual_seed(args.seed), np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)
    raw = task_transitions(run, family, train, qualities)
    norms = fit_normalizers([ds for q in qualities for ds in load_datasets(run.data, family, train, q)])
    o, a = family.obs_dim, family.act_dim

    def norm(rows: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(normalize_transitions(rows, norms, o, a))

    if args.relabel == "gt" and family.name != "point-robot":  # a pool small enough to step under every task
        raw = [r[rng.choice(len(r), min(len(r), args.gt_pool), replace=False)] for r in raw]
    rows = [norm(r) for r in raw]
    sizes = torch.tensor([len(r) for r in rows])
    flat, task_of = torch.cat(rows), torch.repeat_interleave(torch.arange(len(rows)), sizes)
    offsets = torch.cumsum(sizes, 0) - sizes

    def sample_index(tasks: torch.Tensor) -> torch.Tensor:
        return offsets[tasks] + (torch.rand(tasks.shape, generator=gen) * sizes[tasks]).long()

    def sample(tasks: torch.Tensor) -> torch.Tensor:
        return flat[sample_index(tasks)]

    c = cfg.context
    hidden, z_dim = args.hidden or c.enc_hidden, args.z_dim or c.z_dim
    T, B, n = len(train), args.batch, args.negatives
    relabel = None
    features = _features(args.input, flat, o, a, args.relabel_steps, gen)
    d_in = features(flat[:1]).shape[-1]
    if args.method == "corro":
        relabel = Relabeller(args.relabel, flat, task_of, family, train, norms, args.relabel_steps if args.relabel != "gt" else 0, gen)
        enc: torch.nn.Module = CorroEncoder(d_in, 1, z_dim, hidden)
        raw_embed = centered(enc) if args.center else enc.embed
    else:
        enc = FocalEncoder(d_in, 1, z_dim, hidden)
        raw_embed = enc.net

    def embed(x: torch.Tensor) -> torch.Tensor:
        return raw_embed(features(x))

    if relabel is not None and relabel.table is not None:
        own = relabel.table[torch.arange(len(flat)), task_of]
        print(f"simulated {len(flat)} rows x {T} tasks; the own task reproduces the recorded rows to {(own - flat).abs().max().item():.2g} (normalised)")
    relabel_seconds = time.time() - t0
    opt = torch.optim.Adam(enc.parameters(), lr=args.lr)
    loss = torch.zeros(())
    for _ in range(args.steps):
        tasks = torch.randint(0, T, (B,), generator=gen)
        if relabel is None:  # FOCAL: contexts of 16 transitions, two per task
            ctx = torch.stack([sample(tasks) for _ in range(16)], 1)  # [B, 16, D]
            ctx2 = torch.stack([sample(tasks) for _ in range(16)], 1)
            z = embed(torch.cat([ctx, ctx2])).mean(1)
            loss = distance_metric_loss(z, torch.cat([tasks, tasks]))["dml"]
        else:
            m = args.set_size
            tm = tasks[:, None].expand(-1, m)
            src = torch.randint(0, T, tm.shape, generator=gen) if args.anchor == "pooled" else tm
            qi, ki = sample_index(src), sample_index(src)  # [B, m]
            q, k = (relabel(qi, tm, gen), relabel(ki, tm, gen)) if args.anchor != "real" else (flat[qi], flat[ki])
            others = (tasks[:, None] + torch.randint(1, T, (B, n), generator=gen)) % T
            base = ki if args.negatives_of == "positive" else qi
            neg = relabel(base[:, None].expand(-1, n, -1), others[..., None].expand(-1, -1, m), gen)  # [B, n, m, D]: that set under other tasks

            def pooled(x: torch.Tensor) -> torch.Tensor:
                return torch.nn.functional.normalize(embed(x).mean(-2), dim=-1)

            loss = info_nce(pooled(q), pooled(k), pooled(neg), args.temperature)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    enc.eval()
    if relabel is not None:  # how far the negatives' (r, s') lie from the anchor's own (0: copies of it)
        tasks = torch.randint(0, T, (256,), generator=gen)
        qi = sample_index(tasks)
        q = flat[qi]
        others = (tasks[:, None] + torch.randint(1, T, (256, n), generator=gen)) % T
        neg = relabel(qi[:, None].expand(-1, n), others, gen)
        r_gap = (neg[..., o + a] - q[:, None, o + a]).abs().mean().item()
        s_gap = (neg[..., o + a + 1 :] - q[:, None, o + a + 1 :]).norm(dim=-1).mean().item()
        print(f"negatives from the anchor's own (normalised units): |r - r_anchor| {r_gap:.4f}, ||s' - s'_anchor|| {s_gap:.4f}")

    def probe_rows(tasks, quality: str) -> list[torch.Tensor]:
        out = []
        for r in task_transitions(run, family, tasks, (quality,)):
            out.append(norm(r[rng.choice(len(r), min(len(r), args.probe_rows), replace=False)]))
        return out

    Y, Yt = np.stack([t.params for t in train]), np.stack([t.params for t in test])
    res = probe(embed, probe_rows(train, "expert"), probe_rows(test, "expert"), Y, Yt, args.probe_window, rng, args.ridge_lam)
    res.update(final_loss=float(loss.detach()), seconds=time.time() - t0, relabel_seconds=relabel_seconds)
    chance = math.log(n + 1) if relabel is not None else float("nan")
    settings = {
        "env": family.name,
        "method": args.method,
        "relabel": args.relabel if relabel else "-",
        "anchor": args.anchor if relabel else "-",
        "qualities": "+".join(qualities),
        "steps": args.steps,
        "temperature": args.temperature,
        "negatives": n,
        "set_size": args.set_size,
        "input": args.input,
        "lr": args.lr,
        "hidden": hidden,
        "z_dim": z_dim,
        "center": args.center,
        "negatives_of": args.negatives_of,
        "seed": args.seed,
        "ridge_lam": args.ridge_lam,
    }
    print(" ".join(f"{k}={v}" for k, v in settings.items()))
    print(
        f"probe error (leave one task out) {res['loo_error']:.4f} (guessing the mean: {res['guess_error']:.4f}); test tasks {res['test_error']:.4f}; "
        f"test windows of {args.probe_window} {res['window_error']:.4f} (guessing: {res['window_guess']:.4f}); "
        f"task-mean spread / within-task spread {res['spread_ratio']:.3f}; "
        f"training task of a window of {args.probe_window} by the nearest task mean {res['window_task_acc']:.3f} (chance {res['window_task_chance']:.3f}); "
        f"final loss {res['final_loss']:.4f} (chance {chance:.4f}); {res['seconds']:.0f} s"
    )
    if args.csv:
        append_row(args.csv, {**settings, **{k: round(v, 5) for k, v in res.items()}})


def append_row(path: Path, row: dict) -> None:
    """Append `row` to the CSV at `path`; rows written before a column existed get its default
    (a new setting's CORRO value), so the file keeps one header."""
    old: list[dict] = []
    if path.exists():
        with path.open() as f:
            old = list(csv.DictReader(f))
    fields = list(row) + [k for r in old for k in r if k not in row]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(dict.fromkeys(fields)))
        w.writeheader()
        for r in old:
            w.writerow({**COLUMN_DEFAULTS, **r})
        w.writerow(row)


if __name__ == "__main__":
    main()
