"""What a Meta-World episode's actions did, from `goal_probe.py --trace` files, side by side.

For each trace (one solver's episodes on one goal) and each window of steps, the episode-mean of:
the hand-to-object distance (obs 0:3 against 4:7), the object's displacement from where it started,
the gripper's opening (obs 3), the gripper command (action 3; > 0 closes) and the size of the hand's
move command (|action 0:3|). It shows where a solver's plans stop short: never reaching the object,
reaching it without closing, or closing without carrying.

Usage: python bench/planner/metaworld_trace.py ddpm.npz ddim0.npz [--window 50]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def summarise(path: Path, window: int) -> list[str]:
    """Markdown rows, one per window of steps, of the trace at `path`."""
    d = np.load(path)
    obs, act = d["obs"], d["act"]  # [steps, E, dim]
    start = obs[0, :, 4:7]
    rows = []
    for t0 in range(0, len(obs), window):
        o, a = obs[t0 : t0 + window], act[t0 : t0 + window]
        reach = np.linalg.norm(o[..., 0:3] - o[..., 4:7], axis=-1)
        moved = np.linalg.norm(o[..., 4:7] - start, axis=-1)
        vals = (np.nanmean(reach), np.nanmean(moved), np.nanmean(o[..., 3]), np.nanmean(a[..., 3]), np.nanmean(np.linalg.norm(a[..., 0:3], axis=-1)))
        rows.append(f"| {path.stem} | {t0}-{t0 + len(o) - 1} | " + " | ".join(f"{v:.3f}" for v in vals) + " |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("traces", type=Path, nargs="+")
    ap.add_argument("--window", type=int, default=50)
    args = ap.parse_args()
    print("| trace | steps | hand-object (m) | object moved (m) | gripper opening | grip command | move command |")
    print("|---|---|---|---|---|---|---|")
    for p in args.traces:
        returns = np.load(p)["returns"]
        print(f"| {p.stem}: returns {' '.join(f'{r:.1f}' for r in returns)} | | | | | | |")
        print("\n".join(summarise(p, args.window)))


if __name__ == "__main__":
    main()
