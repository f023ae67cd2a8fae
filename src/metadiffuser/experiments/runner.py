"""Run an experiment's arms (reusing finished runs), then tabulate them beside the paper.

    <out>/base/                 the base run (the env's preset; seeds as given)
    <out>/<arm>/                an arm that trains something of its own (reuses base data/context);
                                arms that differ only in the rows they read share one (Arm.run)
    <out>/base/results-<arm>.json   an arm that only changes planner/eval settings
    <out>/<experiment>.md/.csv/.png  the table and a plot

Every stage skips work whose outputs match, and evaluations keep finished records, so an
interrupted experiment continues where it stopped.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from metadiffuser import pipeline
from metadiffuser.checkpoint import atomic_write_text
from metadiffuser.config import RUNTIME_KEYS, Config, with_overrides
from metadiffuser.evaluation.report import csv_table, fraction_of_oracle, markdown_table, read_results
from metadiffuser.experiments.definitions import Arm, Experiment
from metadiffuser.experiments.paper_tables import paper_fraction, paper_value
from metadiffuser.runs import RunDir

EVAL_ONLY = ("planner", "eval", *RUNTIME_KEYS)  # what an eval-only arm may change


def _eval_only(base: Config, cfg: Config) -> bool:
    a, b = base.to_json(), cfg.to_json()
    return all(a[k] == b[k] for k in a if k not in EVAL_ONLY)


def _have(path: Path, cfg: Config) -> bool:
    """results at `path` cover every seed and warm-start of `cfg` with its planner settings."""
    if not path.exists():
        return False
    recs = read_results(path)
    want = {(s, q) for s in cfg.seeds for q in cfg.eval.warm_starts}
    got = {(r["seed"], r["warm_start"]) for r in recs if r.get("planner") == json.loads(json.dumps(cfg.to_json()["planner"]))}
    return want <= got


def run_arm(exp: Experiment, arm: Arm, base: Config, out: Path, log=print, progress: bool = True) -> Path:
    """Make sure the arm's results exist; returns its results.json."""
    base_run = RunDir(out / "base")
    cfg = with_overrides(base, arm.overrides)
    same = cfg.to_json() == base.to_json()  # e.g. the sweep value the preset already has
    if arm.oracle or same or _eval_only(base, cfg):
        if not _have(base_run.results()[0], base):
            pipeline.run_all(base, base_run.root, log=log, progress=progress)
        if arm.oracle or same:
            return base_run.results()[0]
        path = base_run.results(arm.slug)[0]
        if not _have(path, cfg):
            pipeline.evaluate(cfg, base_run, tag=arm.slug, log=log, progress=progress)
        return path
    run = RunDir(out / arm.run_name)
    if not _have(run.results()[0], cfg):
        if not _have(base_run.results()[0], base):
            pipeline.run_all(base, base_run.root, log=log, progress=progress)
        pipeline.run_all(cfg, run.root, log=log, progress=progress, reuse=base_run.root)
    return run.results()[0]


def summarize_arm(exp: Experiment, arm: Arm, path: Path, env: str) -> dict:
    recs = [r for r in read_results(path) if r["warm_start"] == arm.warm_start]
    if not recs:
        raise ValueError(f"{path} has no {arm.warm_start} warm-start records for {arm.column}")
    oracle = float(np.mean([r["oracle_return"] for r in recs]))
    per_seed = [r["oracle_return"] if arm.oracle else r["mean_return"] for r in recs]
    mean = float(np.mean(per_seed))
    pv, pf = paper_value(exp.table, env, arm.column), paper_fraction(exp.table, env, arm.column)
    extra = {}
    if all("success_rate" in r for r in recs):  # Meta-World
        extra["success_rate"] = float(np.mean([r["oracle_success_rate" if arm.oracle else "success_rate"] for r in recs]))
        extra["oracle_success_rate"] = float(np.mean([r["oracle_success_rate"] for r in recs]))
    return {
        "column": arm.column,
        "seeds": len(recs),
        "mean_return": mean,
        "seed_std": float(np.std(per_seed)),
        "oracle_return": oracle,
        "fraction_of_oracle": fraction_of_oracle(mean, oracle),
        "paper_return": float("nan") if pv is None else pv,
        "paper_fraction": float("nan") if pf is None else pf,
        **extra,
    }


COLUMNS = ["column", "seeds", "mean_return", "seed_std", "oracle_return", "fraction_of_oracle", "paper_return", "paper_fraction"]


def run_experiment(exp: Experiment, base: Config, out: Path, log=print, progress: bool = True) -> list[dict]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for arm in exp.arms:
        if not arm.oracle and arm.warm_start not in base.eval.warm_starts:
            log(f"[experiment] {exp.name}: {arm.column} skipped (warm-start {arm.warm_start!r} not in --eval.warm_starts)")
            continue
        log(f"[experiment] {exp.name}: {arm.column}")
        rows.append(summarize_arm(exp, arm, run_arm(exp, arm, base, out, log, progress), base.env))
    write_tables(exp, base, out, rows)
    return rows


def write_tables(exp: Experiment, base: Config, out: Path, rows: list[dict]) -> Path:
    columns = COLUMNS + (["success_rate", "oracle_success_rate"] if rows and all("success_rate" in r for r in rows) else [])
    table = markdown_table(rows, columns)
    missing = f"\nNot implemented yet (paper columns): {', '.join(exp.missing)}.\n" if exp.missing else ""
    text = (
        f"# {exp.title} ({base.env})\n\n{table}\n{missing}{claims_text(exp, rows)}\n"
        f"Preset `{base.preset}`, seeds {list(base.seeds)}; mean over seeds of the per-seed mean return on the test "
        f"tasks, seed_std = std of the seed means. fraction_of_oracle: ours against our Oracle; paper_fraction: the "
        f"paper's number against its Oracle. Base config: `base/config.json`.\n"
    )
    atomic_write_text(out / f"{exp.name}.md", text)
    atomic_write_text(out / f"{exp.name}.csv", csv_table(rows, columns))
    _plot(exp, base, rows, out / f"{exp.name}.png")
    return out / f"{exp.name}.md"


def claims_text(exp: Experiment, rows: list[dict]) -> str:
    """The paper's orderings, each marked as holding or not on these numbers."""
    if not exp.claims:
        return ""
    means = {r["column"]: r["mean_return"] for r in rows}
    lines = []
    for c in exp.claims:
        if not set(c.a) | set(c.b) <= set(means):
            continue  # a column of this claim was not run
        holds, numbers = c.check(means)
        lines.append(f"- {c.text()}: {'holds' if holds else 'does NOT hold'} ({numbers})")
    return "\nThe paper's orderings on our numbers:\n\n" + "\n".join(lines) + "\n" if lines else ""


def _plot(exp: Experiment, base: Config, rows: list[dict], path: Path) -> None:
    from metadiffuser.visualization.figures import plt, save

    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(1.2 * len(rows) + 2, 3))
    ax.bar(x - 0.2, [r["fraction_of_oracle"] for r in rows], 0.4, label="ours")
    ax.bar(x + 0.2, [r["paper_fraction"] for r in rows], 0.4, label="paper")
    ax.set_xticks(x, [r["column"] for r in rows], rotation=20, fontsize=8)
    ax.set_ylabel("fraction of oracle")
    ax.set_title(f"{exp.title} — {base.env}", fontsize=9)
    ax.legend(fontsize=8)
    save(fig, path)
