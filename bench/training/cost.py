"""Return against training core-seconds for several training recipes of one family.

Each recipe is a run directory trained with `--snapshot-every N` (same data and context model as the
others: copy `data/` and `seed_<s>/context.*` from one run, then `metadiffuser train` with the recipe's
flags). Every kept snapshot is evaluated (through `return_vs_steps.py`'s tagged evaluations, so finished
ones are read back) and placed at the diffusion stage's training core-seconds when it was kept (a recipe
without a seed's snapshots is shown with the seeds it has; the curve is the mean over them):
`train_seconds` of the snapshot's metadata x the run's torch threads. Writes OUT.csv (recipe, seed, step,
train_core_seconds, return, ...), OUT.md (the table, each recipe's settings that differ from the first
recipe's, the code revision) and OUT.png (mean return over seeds against core-seconds, one curve per recipe):

    python bench/training/cost.py --recipe preset=runs/tc/cheetah-vel/preset --recipe cos10k=runs/tc/cheetah-vel/cos10k \\
        --seeds 0 --label ddim10 --out docs/results/training-cost-cheetah-vel -- --threads 1 --planner.solver ddim --planner.sample-steps 10

Core-seconds are wall seconds of a one-thread stage; on a machine shared with other jobs they include
the slowdown those cause, so compare recipes trained side by side under the same load.
"""

from __future__ import annotations

import argparse
import csv
import os
import re
import sys
from pathlib import Path

import numpy as np

from metadiffuser.checkpoint import atomic_write_text, read_meta
from metadiffuser.config import Config
from metadiffuser.config_compat import diffusion_fields
from metadiffuser.diagnostics import evaluate_snapshot, snapshot_records
from metadiffuser.evaluation.report import fraction_of_oracle
from metadiffuser.presets import make_config
from metadiffuser.provenance import code_revision
from metadiffuser.runs import RunDir, load_config

COLUMNS = ("recipe", "seed", "step", "train_core_seconds", "return", "std", "oracle", "fraction_of_oracle", "warm_start", "success_rate")
RECIPE_SECTIONS = ("data", "diffusion")  # what a recipe may change: the training data (e.g. episodes per task) and the diffusion training


def core_seconds(run: RunDir, seed: int, step: int, threads: int) -> float:
    """Training core-seconds of the diffusion stage when the step-`step` snapshot was kept."""
    return float(read_meta(run.snapshot(seed, "diffusion", step))["train_seconds"]) * threads


def recipe_rows(name: str, run: RunDir, seeds: list[int], warm: list[str], label: str, extra: list[str], only: list[int] | None = None, cached: bool = False) -> list[dict]:
    rows = []
    threads = load_config(run).threads or os.cpu_count() or 1
    trained = [s for s in seeds if run.snapshots(s, "diffusion")]
    if not trained:
        raise SystemExit(f"recipe {name}: no snapshots for seeds {seeds} in {run.root}; train it with --snapshot-every N")
    for seed in trained:  # a recipe may have fewer seeds than asked for: the table's seed column says which
        for step in [s for s in run.snapshots(seed, "diffusion") if (not only or s in only) and (not cached or snapshot_records(run.root, seed, s, label))]:
            records, _ = evaluate_snapshot(run.root, seed, step, warm, label, extra)
            secs = core_seconds(run, seed, step, threads)
            for r in records:
                frac = fraction_of_oracle(r["mean_return"], r["oracle_return"])
                rows.append({"recipe": name, "seed": seed, "step": step, "train_core_seconds": round(secs, 1), "return": round(r["mean_return"], 3),
                             "std": round(r["std_return"], 3), "oracle": round(r["oracle_return"], 3), "fraction_of_oracle": round(frac, 4), "warm_start": r["warm_start"],
                             "success_rate": round(r["success_rate"], 4) if "success_rate" in r else ""})  # Meta-World records a success rate
            print(f"{name} seed {seed} step {step}: {rows[-1]['return']} at {secs:.0f} core-s", file=sys.stderr, flush=True)
    return rows


def previous_table(prefix: Path, keep_out: set[tuple[str, int]]) -> tuple[list[dict], list[str], str]:
    """Rows of an earlier table (PREFIX.csv) for the (recipe, seed) pairs not in `keep_out` (their runs
    may be gone: run directories do not always survive a change of machine, so a recipe's new seed
    joins the seeds measured before), their settings rows from PREFIX.md for recipes not measured now
    (marked as carried, against that table's preset or first recipe) and a line naming its command and code."""
    given = {name for name, _ in keep_out}
    with open(prefix.with_suffix(".csv"), newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if (r["recipe"], int(r["seed"])) not in keep_out]
    for r in rows:
        for col in ("seed", "step"):
            r[col] = int(r[col])
        for col in ("train_core_seconds", "return", "std", "oracle", "fraction_of_oracle"):
            r[col] = float(r[col])
        r["success_rate"] = float(r["success_rate"]) if r.get("success_rate") else ""  # tables before it had the column, or MuJoCo
    md = prefix.with_suffix(".md").read_text().splitlines() if prefix.with_suffix(".md").exists() else []
    settings = [m.groups() for line in md if (m := re.match(r"^\| (\S+) \| (`.*`|.*'s snapshots.*|carried: .*) \| (\S+) \|$", line))]
    header = next((m.group(1) for line in md if (m := re.match(r"^\| recipe \| settings \(against the `(\w+)` preset\)", line))), None)
    first = f"the {header} preset" if header else settings[0][0] if settings else "?"  # older tables: against their first recipe
    names = list(dict.fromkeys(r["recipe"] for r in rows))
    cells = {n: (c if c.startswith("carried: ") else f"carried: {c} (against {first})", h) for n, c, h in settings}
    missing = ("carried (not in the earlier table)", "-")
    lines = ["| {} | {} | {} |".format(n, *cells.get(n, missing)) for n in names if n not in given]
    command = next((line.split("Command: ", 1)[1] for line in md if "Command: " in line), "(unknown)")
    code = next((line for line in md if line.startswith("Code ")), "Code (unknown).")
    earlier = " ".join(line for line in md if line.startswith("Rows of "))  # what that table had carried itself
    carried = sorted({f"{r['recipe']} seed {r['seed']}" for r in rows})
    note = carried_provenance([(carried, command, code.rstrip("."))] + _provenance(earlier)) if names else ""
    return rows, lines, note


_SENTENCE = re.compile(r"Rows of (.+?) are carried from the earlier table \((.+?); (Code \w+|Code \(unknown\))\)\.")


def _provenance(text: str) -> list[tuple[list[str], str, str]]:
    """The (rows, command, code) of each 'Rows of ... are carried from ...' sentence, newest first."""
    return [(m.group(1).split(", "), m.group(2), m.group(3)) for m in _SENTENCE.finditer(text)]


def carried_provenance(sources: list[tuple[list[str], str, str]]) -> str:
    """One sentence per table a carried row was measured in: `sources` newest first, each naming the
    rows it carried (`recipe seed N`, or a bare recipe for all its seeds). A row names the oldest table
    that has it, where it was measured; the newer tables only carried it on."""
    covered: set[str] = set()
    kept = []
    for names, command, code in reversed(sources):
        own = [n for n in names if n not in covered and n.split(" seed ")[0] not in covered]
        covered.update(names)
        if own:
            kept.append(f"Rows of {', '.join(own)} are carried from the earlier table ({command}; {code}).")
    return " ".join(reversed(kept))


def settings_diff(base: Config, other: Config) -> str:
    """The data and diffusion settings in which `other` differs from `base` (the preset), as flags:
    every field its models read, those that hashes leave out at their neutral value too (a preset may
    move off it), and none of another noise model's."""
    changed = []
    for section in RECIPE_SECTIONS:
        mine, theirs = base.to_json()[section], other.to_json()[section]
        if section == "diffusion":
            theirs = diffusion_fields(theirs)
        changed += [f"--{section}.{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in theirs.items() if mine.get(k) != v]
    return " ".join(changed) or "(the preset)"


def plot(rows: list[dict], path: Path, title: str) -> None:
    from metadiffuser.visualization.figures import plt, save

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    names = list(dict.fromkeys(r["recipe"] for r in rows))
    colours = plt.cm.tab20(np.linspace(0, 1, 20))  # distinct colours for up to 20 recipes, then marker shapes too
    for i, name in enumerate(names):
        mine = [r for r in rows if r["recipe"] == name]
        steps = sorted({r["step"] for r in mine})
        x = [np.mean([r["train_core_seconds"] for r in mine if r["step"] == s]) / 3600 for s in steps]
        y = [np.mean([r["return"] for r in mine if r["step"] == s]) for s in steps]
        n_seeds = len({r["seed"] for r in mine})
        ax.plot(x, y, marker="osD^v"[i // 20 % 5], color=colours[i % 20], label=f"{name} ({n_seeds} seed{'s' if n_seeds > 1 else ''})")
    ax.axhline(rows[0]["oracle"], color="k", ls="--", lw=1, label="our Oracle")
    ax.set_xlabel("diffusion training core-hours")
    ax.set_ylabel("mean test return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recipe", action="append", required=True, metavar="NAME=RUN", help="a recipe's name and run directory (repeat)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--warm-starts", nargs="+", default=["expert"])
    ap.add_argument("--label", default="", help="tags the evaluations made with the planner flags after --")
    ap.add_argument("--out", type=Path, required=True, help="writes OUT.csv, OUT.md, OUT.png")
    ap.add_argument("--steps", type=int, nargs="+", default=None, help="evaluate only these kept steps (default: every snapshot)")
    ap.add_argument("--cached", action="store_true", help="only the snapshots evaluated already (no new evaluation)")
    ap.add_argument("--previous", type=Path, metavar="PREFIX", help="carry PREFIX.csv's rows of recipes not given here (e.g. the table being replaced)")
    ap.add_argument("--raw", action="append", default=[], metavar="NAME", help="also recipe NAME's raw weights beside its EMA (`--eval.weights raw`), as NAME-raw")
    argv = sys.argv[1:]
    cut = argv.index("--") if "--" in argv else len(argv)
    args = ap.parse_args(argv[:cut])
    extra = argv[cut + 1 :]
    if extra and not args.label:
        ap.error("planner flags after -- need --label, so their results do not mix with the defaults'")
    recipes = []
    for item in args.recipe:
        name, sep, path = item.partition("=")
        if not sep or not name or not Path(path, "config.json").exists():
            ap.error(f"--recipe {item!r}: give NAME=RUN with a run directory (config.json) after the =")
        recipes.append((name, RunDir(Path(path))))
    runs = dict(recipes)
    unknown = [n for n in args.raw if n not in runs]
    if unknown:
        ap.error(f"--raw {', '.join(unknown)}: not a recipe name ({', '.join(runs)})")
    rows = [row for name, run in recipes for row in recipe_rows(name, run, args.seeds, args.warm_starts, args.label, extra, args.steps, args.cached)]
    raw_flags = [*extra, "--eval.weights", "raw"]
    rows += [row for name in args.raw for row in recipe_rows(f"{name}-raw", runs[name], args.seeds, args.warm_starts, f"{args.label}-raw", raw_flags, args.steps, args.cached)]
    measured = {(r["recipe"], r["seed"]) for r in rows}
    carried, carried_settings, carried_note = previous_table(args.previous, measured) if args.previous else ([], [], "")
    rows += carried
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out.with_suffix(".csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    cfgs = {name: load_config(run) for name, run in recipes}
    first = cfgs[recipes[0][0]]
    env, preset = first.env, first.preset
    base = make_config(env, preset)  # each recipe's flags against the preset it ran on
    lines = [f"# Return against diffusion training core-seconds: {env}", "",
             f"Seeds {', '.join(map(str, args.seeds))}; warm start {', '.join(args.warm_starts)}; evaluation flags: `{' '.join(extra) or '(the run config)'}`.",
             f"Plot: `{args.out.with_suffix('.png').name}`. Command: `python bench/training/cost.py {' '.join(argv)}`", "",
             f"| recipe | settings (against the `{preset}` preset) | config hash (diffusion) |", "|---|---|---|"]
    lines += [f"| {name} | `{settings_diff(base, cfgs[name])}` | {cfgs[name].section_hash('data', 'context', 'diffusion')} |" for name, _ in recipes]
    raw_note = "snapshots, planning with the raw weights (`--eval.weights raw`) in place of the EMA's"
    lines += [f"| {name}-raw | {name}'s {raw_note} | {cfgs[name].section_hash('data', 'context', 'diffusion')} |" for name in args.raw]
    lines += carried_settings + (["", carried_note] if carried_note else [])
    lines += ["", "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(str(r[c]) for c in COLUMNS) + " |" for r in rows]
    lines += ["", f"Code {code_revision()}."]
    atomic_write_text(args.out.with_suffix(".md"), "\n".join(lines) + "\n")
    plot(rows, args.out.with_suffix(".png"), f"{env}: return against training cost")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
