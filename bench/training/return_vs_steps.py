"""Return against diffusion training steps, from the snapshots a run kept (`--snapshot-every N`).

Evaluates every kept snapshot of one seed (tagged evaluations `step<N>[-<label>]`, so the run's own
results stay as they are; finished ones are read back, not redone) and prints one Markdown row per
step with the mean return, its fraction of the Oracle and the evaluation's wall time. Extra planner
flags (a faster solver, say) go to every evaluation and name the tag:

    metadiffuser run --env cheetah-vel --seeds 2 --out RUN --snapshot-every 5000
    python bench/training/return_vs_steps.py RUN --seed 2 --warm-starts expert
    python bench/training/return_vs_steps.py RUN --seed 2 --warm-starts expert --label ddim10 -- --planner.solver ddim --planner.sample-steps 10
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from metadiffuser.diagnostics import evaluate_snapshot
from metadiffuser.evaluation.report import fraction_of_oracle
from metadiffuser.runs import RunDir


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
    print("| steps | warm start | return | std | fraction of Oracle | success | eval minutes |")
    print("|---|---|---|---|---|---|---|")
    for step in steps:
        records, seconds = evaluate_snapshot(args.run, args.seed, step, args.warm_starts, args.label, args.extra)
        minutes = "-" if seconds is None else f"{seconds / 60:.1f}"
        for r in records:
            frac = fraction_of_oracle(r["mean_return"], r["oracle_return"])
            success = f"{r['success_rate']:.2f}" if "success_rate" in r else "-"  # Meta-World only
            print(f"| {step} | {r['warm_start']} | {r['mean_return']:.3f} | {r['std_return']:.3f} | {frac:.3f} | {success} | {minutes} |", flush=True)


if __name__ == "__main__":
    main()
