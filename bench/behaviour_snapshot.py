"""Fingerprints of the pipeline's behaviour, to show a refactor changed nothing.

Usage: python bench/behaviour_snapshot.py --out DIR [--default] [--threads 1]

Runs the quick preset once per agent / generator / encoder (MetaDiffuser, UDiffuser, CVAE-Planner,
Prompt-DT, Ours+GT, Ours+CORRO on Point-Robot, and MetaDiffuser on Cheetah-Vel) in DIR/<name>, and
with --default also the README's default job (cpu preset, Point-Robot) in DIR/default, then prints
the sha256 of each run's results.json. Run it on two commits with the same thread count and compare.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

from metadiffuser.cli import main as cli

ARMS = {
    "metadiffuser": [],
    "udiffuser": ["--diffusion.beta", "1"],
    "cvae-planner": ["--diffusion.generator", "cvae"],
    "prompt-dt": ["--agent", "prompt-dt"],
    "ours-gt": ["--context.encoder", "gt"],
    "ours-corro": ["--context.encoder", "corro"],
    "cheetah-vel": ["--env", "cheetah-vel", "--data.episodes_per_task", "1", "--eval.warm_starts", "expert"],
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--default", action="store_true", help="also the README's default job (~9 min alone on 2 cores)")
    p.add_argument("--threads", default="1")
    a = p.parse_args()
    runs = {name: ["run", "--preset", "quick", *args] for name, args in ARMS.items()}
    if a.default:
        runs["default"] = ["run"]
    digests = {}
    for name, args in runs.items():
        out = a.out / name
        if cli([*args, "--out", str(out), "--quiet", "--threads", a.threads]) != 0:
            sys.exit(f"{name} failed")
        digests[name] = hashlib.sha256((out / "results.json").read_bytes()).hexdigest()
    (a.out / "digests.json").write_text(json.dumps(digests, indent=2))
    for name, d in digests.items():
        print(f"{name:14s} {d}")


if __name__ == "__main__":
    main()
