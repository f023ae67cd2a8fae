"""Return against diffusion training steps, from the snapshots a run kept (`--snapshot-every N`).

Evaluates every kept snapshot of one seed (tagged evaluations `step<N>[-<label>]`, so the run's own
results stay as they are; finished ones are read back, not redone) and prints one Markdown row per
step with the mean return, its fraction of the Oracle and the evaluation's wall time. Extra planner
flags (a faster solver, say) go to every evaluation and name the tag:

    metadiffuser run --env cheetah-vel --seeds 2 --out RUN --snapshot-every 5000
    python bench/return_vs_steps.py RUN --seed 2 --warm-starts expert
    python bench/return_vs_steps.py RUN --seed 2 --warm-starts expert --label ddim10 -- --planner.solver ddim --planner.sample-steps 10
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

from metadiffuser.cli import main as cli
from metadiffuser.evaluation.report import fraction_of_oracle
from metadiffuser.runs import RunDir


def evaluate_snapshot(run: Path, seed: int, step: int, warm: list[str], label: str, extra: list[str]) -> tuple[list[dict], float | None]:
    """The records of one snapshot's evaluation of `seed`, and its wall time when it ran now (None: read back).
    A results file is read back only for the records of this seed: `step<N>[-<label>]` holds the seed first
    evaluated under it, other seeds go to `step<N>[-<label>]-seed<S>` (one tag per seed, so none overwrites another)."""
    base = f"step{step}" + (f"-{label}" if label else "")
    for tag in (base, f"{base}-seed{seed}"):
        path = run / f"results-{tag}.json"
        if path.exists():
            mine = [r for r in json.loads(path.read_text()) if r.get("seed") == seed]
            if mine:
                return mine, None
    tag = base if not (run / f"results-{base}.json").exists() else f"{base}-seed{seed}"
    results = run / f"results-{tag}.json"
    t0 = time.time()
    args = ["evaluate", "--out", str(run), "--seeds", str(seed), "--tag", tag, "--eval.snapshot", str(step), "--eval.warm-starts", *warm, "--quiet", *extra]
    with contextlib.redirect_stdout(sys.stderr):  # the evaluation's own report; stdout keeps this table
        rc = cli(args)
    if rc != 0:
        raise SystemExit(f"evaluation of step {step} failed: metadiffuser {' '.join(args)}")
    return json.loads(results.read_text()), time.time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--warm-starts", nargs="+", default=["expert"])
    ap.add_argument("--label", default="", help="names the tag of evaluations with extra planner flags")
    ap.add_argument("--steps", type=int, nargs="*", help="only these kept steps (default: all)")
    argv = sys.argv[1:]
    cut = argv.index("--") if "--" in argv else len(argv)  # planner flags after --, passed to every evaluation
    args = ap.parse_args(argv[:cut])
    args.extra = argv[cut + 1 :]
    if args.extra and not args.label:
        ap.error("extra planner flags need --label, so their results do not mix with the defaults'")
    kept = RunDir(args.run).snapshots(args.seed, "diffusion")
    if not kept:
        raise SystemExit(f"no snapshots for seed {args.seed} in {args.run}: train it with --snapshot-every N")
    steps = [s for s in kept if not args.steps or s in args.steps]
    print("| steps | warm start | return | std | fraction of Oracle | eval minutes |")
    print("|---|---|---|---|---|---|")
    for step in steps:
        records, seconds = evaluate_snapshot(args.run, args.seed, step, args.warm_starts, args.label, args.extra)
        minutes = "-" if seconds is None else f"{seconds / 60:.1f}"
        for r in records:
            frac = fraction_of_oracle(r["mean_return"], r["oracle_return"])
            print(f"| {step} | {r['warm_start']} | {r['mean_return']:.3f} | {r['std_return']:.3f} | {frac:.3f} | {minutes} |", flush=True)


if __name__ == "__main__":
    main()
