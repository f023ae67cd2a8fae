"""Expert learners side by side: evaluation return against env steps, and env steps per second.

Usage:
    python bench/experts/learners.py --run sac=runs/experts/hopper-param --run crossq=DIR [...] \\
        --out docs/results/expert-learners-hopper-param [--target 429.6]

Each run is a `metadiffuser expert train` directory; its `progress.jsonl` holds the evaluations made
during training (the test tasks, ~10 episodes, deterministic actor) and the seconds since its process
started. Writes `<out>.csv` (learner, step, eval_return, env_steps_per_s), `<out>.md` (one row per
learner: its settings against the family's default, the return at fixed steps, the best, the speed)
and `<out>.png` (one curve per learner, the target as a dashed line).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from metadiffuser.experts.config import read_expert_config
from metadiffuser.experts.export import read_progress
from metadiffuser.experts.sac import default_expert_config

MARKS = (20_000, 60_000, 100_000, 150_000, 300_000, 600_000)


def rates(recs: list[dict]) -> list[float]:
    """Env steps per second between consecutive evaluations of one process (a resume restarts the
    clock: an interval whose seconds went down is that process's first and has no rate)."""
    out = [float("nan")]
    for a, b in zip(recs, recs[1:]):
        dt = b["seconds"] - a["seconds"]
        out.append((b["step"] - a["step"]) / dt if dt > 0 else float("nan"))
    return out


def settings(run: Path) -> str:
    """The run's expert settings that differ from its family's default recipe."""
    cfg = read_expert_config(run)
    base = default_expert_config(cfg.env).to_json()
    skip = {"steps", "eval_every", "threads", "device", "seed"}
    return ", ".join(f"{k}={v}" for k, v in cfg.to_json().items() if k not in skip and base.get(k) != v) or "default"


def at(recs: list[dict], step: int) -> float | None:
    """The return of the last evaluation at or before `step` if the run got that far."""
    before = [r["eval_return"] for r in recs if r["step"] <= step]
    return before[-1] if before and recs[-1]["step"] >= step else None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", action="append", required=True, metavar="LABEL=DIR")
    p.add_argument("--out", required=True, type=Path, help="path prefix of the .csv/.md/.png")
    p.add_argument("--target", type=float, default=None, help="a return to draw (e.g. the paper's Oracle)")
    a = p.parse_args()
    runs = dict(r.split("=", 1) for r in a.run)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    rows, table = [], []
    for label, d in runs.items():
        recs = read_progress(Path(d))
        if not recs:
            raise SystemExit(f"{d} has no evaluations (progress.jsonl)")
        speed = rates(recs)
        rows += [(label, r["step"], r["eval_return"], s) for r, s in zip(recs, speed)]
        best = max(recs, key=lambda r: r["eval_return"])
        marks = [at(recs, m) for m in MARKS]
        table.append([label, settings(Path(d))] + ["" if m is None else f"{m:.1f}" for m in marks]
                     + [f"{best['eval_return']:.1f} @ {best['step'] // 1000}k", f"{np.nanmedian(speed):.0f}"])
    with open(a.out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["learner", "step", "eval_return", "env_steps_per_s"])
        w.writerows(rows)
    head = ["learner", "settings (against the default recipe)"] + [f"{m // 1000}k" for m in MARKS] + ["best", "env steps/s"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(r) + " |" for r in table]
    a.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plot(rows, a.out.with_suffix(".png"), a.target)


def plot(rows: list[tuple], path: Path, target: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for label in dict.fromkeys(r[0] for r in rows):
        pts = [(s, ret) for lab, s, ret, _ in rows if lab == label]
        ax.plot([s / 1000 for s, _ in pts], [ret for _, ret in pts], marker=".", label=label)
    if target is not None:
        ax.axhline(target, ls="--", c="k", lw=1, label=f"target {target:g}")
    ax.set_xlabel("env steps (k)")
    ax.set_ylabel("evaluation return (test tasks)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"wrote {path.with_suffix('.csv')}, .md, .png")


if __name__ == "__main__":
    main()
