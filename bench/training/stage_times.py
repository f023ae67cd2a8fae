"""Training time of every stage of the given runs, from their checkpoints' metadata.

Each stage checkpoint's JSON records `train_seconds`: the stage's wall time, summed over every process
it ran in since commit 66a08b7 (a stage resumed by earlier code counts only its last part). Usage:
python bench/training/stage_times.py RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", type=Path, nargs="+")
    args = ap.parse_args()
    print("| run | seed | stage | minutes |")
    print("|---|---|---|---|")
    for run in args.runs:
        for meta_path in sorted(run.glob("seed_*/*.json")):
            if meta_path.name.endswith(".state.json"):
                continue
            meta = json.loads(meta_path.read_text())
            if "train_seconds" in meta:
                print(f"| {run} | {meta.get('seed')} | {meta_path.stem} | {meta['train_seconds'] / 60:.1f} |")


if __name__ == "__main__":
    main()
