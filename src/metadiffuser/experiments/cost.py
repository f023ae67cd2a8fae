"""What a table's numbers cost: the core-seconds of the collection, training and evaluation behind its rows.

Every stage records its own wall seconds: a collection in the data folder's timing.json, a
trained model its `train_seconds` (in its checkpoint's metadata, resumed processes included), an
evaluation its `seconds` (in the run's timings file). Core-seconds are those times the threads (or
worker processes) the stage ran on. On a machine shared with other jobs, wall seconds include the
time those jobs took, so the cost is what the runs took where they ran, not the least they could take.

A table counts everything its rows read, whether this run of the experiment made it or an earlier
one did (a warm-start table that reuses the main table's runs costs what those runs cost). A model
that an arm copied from the base run is counted once.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from metadiffuser.data.storage import read_collect_timing, read_index
from metadiffuser.evaluation.report import read_results
from metadiffuser.runs import RunDir, load_config

CORE_HOUR = 3600.0


@dataclass(frozen=True)
class TableCost:
    """Core-seconds per kind of work, and how many pieces of work had no time of their own recorded."""

    collect: float
    train: float
    evaluate: float
    untimed_collections: int = 0  # datasets collected before collections were timed: not counted
    estimated_evaluations: int = 0  # evaluations from before their seconds were kept: policy time only

    @property
    def total(self) -> float:
        return self.collect + self.train + self.evaluate

    def text(self) -> str:
        """One sentence for a table's footer."""
        notes = []
        if self.untimed_collections:
            notes.append(f"{self.untimed_collections} collection(s) made before collections were timed are not counted")
        if self.estimated_evaluations:
            notes.append(f"{self.estimated_evaluations} evaluation(s) made before evaluations were timed count their planner's time only")
        tail = f" ({'; '.join(notes)})" if notes else ""
        return (
            f"Cost: {_hours(self.total)} core-hours (collection {_hours(self.collect)}, training {_hours(self.train)}, evaluation "
            f"{_hours(self.evaluate)}): each stage's wall seconds x its threads, for everything the rows read{tail}."
        )


def _hours(seconds: float) -> str:
    return f"{seconds / CORE_HOUR:.2f}"


def _threads(run: RunDir) -> int:
    return load_config(run).threads or os.cpu_count() or 1


def _timings_path(results: Path) -> Path:
    """The timings file written beside a results file of the same tag (`results-<tag>.json`)."""
    tag = results.stem[len("results-") :] if results.stem.startswith("results-") else ""
    return RunDir(results.parent).timings(tag)


def _checkpoint_metas(run: RunDir, seed: int) -> Iterable[dict]:
    """The metadata of every finished model of one seed (not the periodic training states)."""
    for path in sorted(run.seed_dir(seed).glob("*.json")):
        if path.name.endswith(".state.json"):
            continue
        meta = json.loads(path.read_text())
        if isinstance(meta, dict) and "train_seconds" in meta and "kind" in meta:
            yield meta


def table_cost(results_files: Iterable[Path]) -> TableCost:
    """The cost of the runs behind `results_files` (each a run's `results[-<tag>].json`), counting
    the seeds those files hold."""
    collect = train = evaluate = 0.0
    untimed, estimated = 0, 0
    seen_models: set[tuple] = set()
    seen_data: set[str] = set()
    for results in dict.fromkeys(Path(p) for p in results_files):
        run = RunDir(results.parent)
        threads = _threads(run)
        seeds = sorted({int(r["seed"]) for r in read_results(results)})
        index = read_index(run.data) or {}
        timing = read_collect_timing(run.data)
        data_key = json.dumps([index.get("settings"), timing], sort_keys=True)
        if index and data_key not in seen_data:  # an arm's copy of the base run's data counts once
            seen_data.add(data_key)
            if timing is not None:
                collect += float(timing["seconds"]) * int(timing.get("workers", 1))
            else:
                untimed += 1
        for seed in seeds:
            for meta in _checkpoint_metas(run, seed):
                key = (meta["kind"], meta.get("config_hash"), seed, float(meta["train_seconds"]))
                if key not in seen_models:
                    seen_models.add(key)
                    train += float(meta["train_seconds"]) * threads
        evals = _timings_path(results)
        episode_length = float(index.get("family", {}).get("episode_length", 0))
        for t in json.loads(evals.read_text()) if evals.exists() else []:
            if int(t["seed"]) not in seeds:
                continue
            if "seconds" in t:
                evaluate += float(t["seconds"]) * threads
            else:
                evaluate += float(t["ms_per_step"]) / 1000.0 * episode_length * threads
                estimated += 1
    return TableCost(collect, train, evaluate, untimed, estimated)
