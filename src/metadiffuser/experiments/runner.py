"""Run an experiment's arms (reusing finished runs), then tabulate them beside the paper.

    <out>/base/                 the base run (the env's preset; seeds as given)
    <out>/<arm>/                an arm that trains something of its own (reuses base data/context);
                                arms that differ only in the rows they read share one (Arm.run)
    <out>/base/results-<arm>.json   an arm that only changes planner/eval settings
    <out>/<experiment>.md/.csv/.png  the table and a plot

Every stage skips work whose outputs match, and evaluations keep finished records, so an
interrupted experiment continues where it stopped. The work is a graph of jobs (experiments/jobs.py)
that runs here, in order, or on a Ray cluster (`--executor ray`) with the same results.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from metadiffuser.checkpoint import atomic_write_text
from metadiffuser.config import Config, with_overrides
from metadiffuser.evaluation.report import csv_table, fraction_of_oracle, markdown_table, read_results
from metadiffuser.experiments.carried import ColumnRecords, carried_text, carry_hash, merge, read_records, records_path, write_records
from metadiffuser.experiments.cost import TableCost, table_cost
from metadiffuser.experiments.definitions import Arm, Experiment
from metadiffuser.experiments.jobs import Job, LocalExecutor, eval_only, run_jobs, settings_diff, tagged_evaluation
from metadiffuser.experiments.paper_tables import paper_fraction, paper_value
from metadiffuser.presets import make_config
from metadiffuser.provenance import code_revision, provenance_line
from metadiffuser.runs import RunDir
from metadiffuser.runtime import Log


def plan_experiment(exp: Experiment, base: Config, out: Path, arm_seeds: tuple[int, ...] | None = None) -> tuple[list[Job], dict[str, Path]]:
    """The jobs that make every arm's results (base run first, then the arms in order), and the
    results.json each arm's row is read from. An arm that changes only planner / evaluation
    settings is a tagged evaluation of the base run; one that trains is a run of its own that
    copies the base run's datasets and context models where they match; arms with the same
    `Arm.run` share one run. `arm_seeds` (a subset of the base's seeds) are the seeds of the arms that
    train, so the base run can have more seeds than the baselines where compute is short.
    Only the jobs some arm's results need are kept: `--arms UDiffuser` trains the base run's
    context model (which the arm copies) but not the base's planner, and the Oracle's row then
    reads the arm's own results (every evaluation records the Oracle's return beside its own)."""
    if arm_seeds is not None and not set(arm_seeds) <= set(base.seeds):
        raise ValueError(f"--arm-seeds {list(arm_seeds)} must be among --seeds {list(base.seeds)}")
    base_root = out / "base"
    base_jobs = run_jobs(base, base_root)
    base_tag = base_jobs[-1].tag  # the experiment's own planner / eval settings on an existing base run
    jobs: dict[str, Job] = {j.key: j for j in base_jobs}
    base_target = (RunDir(base_root).results(base_tag)[0], base_jobs[-1].key)
    targets: dict[str, tuple[Path, str]] = {}  # column -> (its results file, the job that writes it)
    for arm in exp.arms:
        cfg = with_overrides(base, arm.overrides)
        if arm.oracle:
            continue
        if cfg.to_json() == base.to_json():  # e.g. the sweep value the preset already has
            targets[arm.column] = base_target
        elif eval_only(base, cfg):
            tag = f"{arm.slug}-{base_tag}" if base_tag else arm.slug
            arm_jobs = tagged_evaluation(cfg, base_root, tag)
            for job in arm_jobs:
                jobs.setdefault(job.key, job)
            targets[arm.column] = (RunDir(base_root).results(tag)[0], arm_jobs[-1].key)
        else:
            root = out / arm.run_name
            if arm_seeds is not None:
                cfg = replace(cfg, seeds=arm_seeds)
            arm_jobs = run_jobs(cfg, root, reuse=base_root, base=(base, base_root))
            for job in arm_jobs:
                jobs.setdefault(job.key, job)
            targets[arm.column] = (RunDir(root).results(arm_jobs[-1].tag)[0], arm_jobs[-1].key)
    # the Oracle's row: the base's results where they are made anyway, else the first arm's
    oracle_target = base_target if base_target in targets.values() or not targets else next(iter(targets.values()))
    targets.update({arm.column: oracle_target for arm in exp.arms if arm.oracle})
    needed = _ancestors(jobs, [key for _, key in targets.values()])
    paths = {arm.column: targets[arm.column][0] for arm in exp.arms}
    return [j for j in jobs.values() if j.key in needed], paths


def _ancestors(jobs: dict[str, Job], keys: list[str]) -> set[str]:
    """`keys` and every job they depend on, directly or not."""
    seen: set[str] = set()
    todo = list(keys)
    while todo:
        key = todo.pop()
        if key not in seen:
            seen.add(key)
            todo.extend(jobs[key].deps)
    return seen


def arm_records(arm: Arm, path: Path) -> list[dict]:
    """The records of `arm`'s column in its results file: one per seed, of the arm's warm start."""
    return [r for r in read_results(path) if r["warm_start"] == arm.warm_start]


def summarize_arm(exp: Experiment, arm: Arm, recs: list[dict], env: str) -> dict:
    if not recs:
        raise ValueError(f"no {arm.warm_start} warm-start records for {arm.column}")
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


def run_experiment(
    exp: Experiment,
    base: Config,
    out: Path,
    log: Log = print,
    progress: bool = True,
    executor=None,
    arm_seeds: tuple[int, ...] | None = None,
    carry: Path | None = None,
) -> list[dict]:
    """Runs the experiment's jobs on `executor` (default: LocalExecutor, here and in order; a
    RayExecutor spreads them over a cluster with the same results), then writes its tables. With
    `carry` (a folder tables were published to), the seeds and left-out columns its records hold
    under the same config hash join the table (experiments/carried.py)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arms = []
    for arm in exp.arms:
        if not arm.oracle and arm.warm_start not in base.eval.warm_starts:
            log(f"[experiment] {exp.name}: {arm.column} skipped (warm-start {arm.warm_start!r} not in --eval.warm_starts)")
            continue
        arms.append(arm)
    jobs, paths = plan_experiment(replace(exp, arms=tuple(arms)), base, out, arm_seeds)
    log(f"[experiment] {exp.name}: {len(jobs)} jobs for {len(arms)} arms: {', '.join(a.column for a in arms)}")
    (executor or LocalExecutor()).run(jobs, log, progress)
    source = records_path(carry, exp.name, base.env) if carry is not None else None
    published = read_records(source, base.env) if source is not None else {}
    code = code_revision()
    columns: list[tuple[Arm, str, list[dict], list[dict]]] = []  # arm, config hash, its records, the carried ones
    for arm in _table_arms(exp, arms):
        own = [{**r, "code": r.get("code", code)} for r in arm_records(arm, paths[arm.column])] if arm.column in paths else []
        want = carry_hash(base if arm.oracle else with_overrides(base, arm.overrides))
        recs, extra, why = merge(own, published.get(arm.column), want, arm.warm_start)
        if why:
            log(f"[experiment] {why}")
        if extra:
            log(f"[experiment] {arm.column}: seeds {[r['seed'] for r in extra]} carried from {source}")
        if recs or arm.column in paths:  # an arm of this run without records is an error (summarize_arm)
            columns.append((arm, want, recs, extra))
    rows = [summarize_arm(exp, arm, recs, base.env) for arm, _, recs, _ in columns]
    write_records(out / f"{exp.name}.records.json", base.env, [ColumnRecords(arm.column, h, tuple(recs)) for arm, h, recs, _ in columns])
    shown = replace(exp, dropped=tuple(a for a in exp.dropped if a.column not in {arm.column for arm, *_ in columns}))
    note = carried_text({arm.column: extra for arm, _, _, extra in columns}, f"`{source}`") if source is not None else ""
    write_tables(shown, base, out, rows, arm_seeds, cost=table_cost(paths[arm.column] for arm in arms), note=note)
    return rows


def _table_arms(exp: Experiment, arms: list[Arm]) -> list[Arm]:
    """The run's arms, then the arms `--arms` left out (their columns can only come from carried
    records), the Oracle last."""
    ordered = [a for a in arms if not a.oracle] + list(exp.dropped)
    return ordered + [a for a in arms if a.oracle]


def write_tables(
    exp: Experiment, base: Config, out: Path, rows: list[dict], arm_seeds: tuple[int, ...] | None = None, cost: TableCost | None = None, note: str = ""
) -> Path:
    """The table as Markdown (with the paper's orderings, the cost of its runs and the settings that
    made it) and CSV (the rows alone, so that the same runs give the same bytes), and its plot."""
    columns = COLUMNS + (["success_rate", "oracle_success_rate"] if rows and all("success_rate" in r for r in rows) else [])
    table = markdown_table(rows, columns)
    missing = f"\nNot implemented yet (paper columns): {', '.join(exp.missing)}.\n" if exp.missing else ""
    if exp.left_out:
        missing += f"\nLeft out of this run (`--arms`): {', '.join(exp.left_out)}.\n"
    missing += note
    cost_line = f"{cost.text()}\n\n" if cost else ""
    text = (
        f"# {exp.title} ({base.env})\n\n{table}\n{missing}{claims_text(exp, rows)}\n{cost_line}"
        f"Preset `{base.preset}`, seeds {list(base.seeds)}{_arm_seeds_text(base, arm_seeds)}; mean over seeds of the per-seed mean return on the test "
        f"tasks, seed_std = std of the seed means. fraction_of_oracle: ours against our Oracle; paper_fraction: the "
        f"paper's number against its Oracle. Base config: `base/config.json`.{_settings_text(base)} {provenance_line(base)}\n"
    )
    atomic_write_text(out / f"{exp.name}.md", text)
    atomic_write_text(out / f"{exp.name}.csv", csv_table(rows, columns))
    _plot(exp, base, rows, out / f"{exp.name}.png")
    return out / f"{exp.name}.md"


def _settings_text(base: Config) -> str:
    """The planner / evaluation settings in which the table departs from its preset (e.g. a faster solver)."""

    diff = settings_diff(make_config(base.env, base.preset), base)
    return " Planner / evaluation settings other than the preset's: " + ", ".join(f"{k} {v}" for k, v in diff) + "." if diff else ""


def _arm_seeds_text(base: Config, arm_seeds: tuple[int, ...] | None) -> str:
    if arm_seeds is None or set(arm_seeds) == set(base.seeds):
        return ""
    return f" (arms that train models of their own: seeds {list(arm_seeds)}; the `seeds` column counts each row's)"


def publish_tables(exp: Experiment, env: str, out: Path, dest: Path) -> list[Path]:
    """Copies the experiment's Markdown and CSV tables to `dest/<experiment>-<env>.md|.csv`: the
    names docs/results/ keeps them under (the Markdown ends with the code revision and config hash),
    and its per-seed records to `dest/records/<experiment>-<env>.json`, which `--carry dest` reads."""
    dest.mkdir(parents=True, exist_ok=True)
    sources = {dest / f"{exp.name}-{env}.{ext}": out / f"{exp.name}.{ext}" for ext in ("md", "csv")}
    sources[records_path(dest, exp.name, env)] = out / f"{exp.name}.records.json"
    for src in sources.values():
        if not src.exists():
            raise FileNotFoundError(f"{src} does not exist: run the experiment before publishing its tables")
    for target, src in sources.items():
        target.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(target, src.read_text())
    return list(sources)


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
