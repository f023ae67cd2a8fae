"""The cost line of an experiment's table: core-seconds of collection, training and evaluation,
each counted once however many arms read it, and only for the seeds the table's rows hold."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from metadiffuser.config import with_overrides
from metadiffuser.data.storage import read_collect_timing, write_collect_timing
from metadiffuser.evaluation.report import make_record
from metadiffuser.experiments.cost import TableCost, table_cost
from metadiffuser.presets import make_config
from metadiffuser.runs import RunDir, save_config


def _write(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def _run(root, threads, seeds, models, timings, data_from=None):
    """A finished run as the pipeline leaves it: config, data index (+ timing), checkpoint metadata,
    results and timings (no tensors: the cost reads metadata only)."""
    run = RunDir(root)
    save_config(run, with_overrides(make_config("point-robot", "quick"), {"threads": threads, "seeds": tuple(seeds)}))
    if data_from is None:
        _write(run.data / "index.json", {"family": {"name": "point-robot", "episode_length": 20}, "settings": {"data": 1}})
        write_collect_timing(run.data, 10.0, 2)
    else:
        shutil.copytree(RunDir(data_from).data, run.data)
    for seed, name, kind, config_hash, seconds in models:
        _write(run.seed_dir(seed) / f"{name}.json", {"kind": kind, "config_hash": config_hash, "train_seconds": seconds})
    oracle = np.full(2, -4.0)
    recs = [make_record("point-robot", "metadiffuser", "expert", s, np.full(2, -5.0), oracle) for s in seeds]
    _write(run.root / "results.json", recs)
    _write(run.timings(), timings)
    return run.root / "results.json"


def test_each_stage_counts_once_at_its_threads_for_the_tables_seeds(tmp_path):
    base = _run(
        tmp_path / "base", threads=2, seeds=[0],
        models=[(0, "context", "context", "c", 100.0), (0, "diffusion", "diffusion", "d", 200.0), (1, "diffusion", "diffusion", "d", 999.0)],
        timings=[{"seed": 0, "warm_start": "expert", "ms_per_step": 50.0, "seconds": 3.0},
                 {"seed": 0, "warm_start": "medium", "ms_per_step": 100.0},  # from before evaluations kept their seconds
                 {"seed": 1, "warm_start": "expert", "ms_per_step": 50.0, "seconds": 500.0}],  # seed 1 is not in the table
    )
    _write(tmp_path / "base" / "seed_0" / "diffusion.state.json", {"kind": "diffusion", "config_hash": "d", "train_seconds": 77.0})  # a stage in progress
    arm = _run(
        tmp_path / "udiffuser", threads=1, seeds=[0], data_from=tmp_path / "base",
        models=[(0, "context", "context", "c", 100.0), (0, "diffusion", "diffusion", "u", 50.0)],  # the context model is the base's copy
        timings=[{"seed": 0, "warm_start": "expert", "ms_per_step": 40.0, "seconds": 4.0}],
    )
    cost = table_cost([base, arm, base])  # the Oracle's row reads the base's results again
    assert cost.collect == pytest.approx(10.0 * 2)  # once, though the arm holds a copy of the data
    assert cost.train == pytest.approx((100.0 + 200.0) * 2 + 50.0 * 1)
    assert cost.evaluate == pytest.approx((3.0 + 0.1 * 20) * 2 + 4.0 * 1)  # the old evaluation: ms per step x episode length
    assert (cost.untimed_collections, cost.estimated_evaluations) == (0, 1)
    assert cost.total == pytest.approx(cost.collect + cost.train + cost.evaluate)


def test_untimed_collections_are_named_not_guessed(tmp_path):
    results = _run(tmp_path / "base", threads=1, seeds=[0], models=[], timings=[])
    (tmp_path / "base" / "data" / "timing.json").unlink()
    assert read_collect_timing(tmp_path / "base" / "data") is None
    cost = table_cost([results])
    assert cost.collect == 0.0 and cost.untimed_collections == 1
    assert "1 collection(s) made before collections were timed are not counted" in cost.text()


def test_the_cost_line_is_in_the_markdown_table_and_not_in_its_csv(tmp_path):
    from metadiffuser.experiments.definitions import get_experiment
    from metadiffuser.experiments.runner import write_tables

    row = {"column": "MetaDiffuser", "seeds": 1, "mean_return": -4.1, "seed_std": 0.0, "oracle_return": -3.75,
           "fraction_of_oracle": 0.9, "paper_return": -4.48, "paper_fraction": 0.88}
    cost = TableCost(collect=36.0, train=7200.0, evaluate=360.0)
    write_tables(get_experiment("main"), make_config("point-robot", "quick"), tmp_path, [row], cost=cost)
    assert "Cost: 2.11 core-hours (collection 0.01, training 2.00, evaluation 0.10)" in (tmp_path / "main.md").read_text()
    assert "Cost" not in (tmp_path / "main.csv").read_text()


def test_a_collection_records_its_time_beside_the_index_not_in_it(tmp_path):
    """Evaluations digest the data index to identify the data, so the collection's wall time is kept
    in a file of its own: collecting the same data again leaves the index's bytes as they were."""
    from metadiffuser.pipeline import collect

    cfg = with_overrides(make_config("point-robot", "quick"), {"seeds": (0,), "threads": 1})
    run = RunDir(tmp_path / "run")
    save_config(run, cfg)
    collect(cfg, run, progress=False, log=lambda *_: None)
    first, timing = (run.data / "index.json").read_bytes(), read_collect_timing(run.data)
    assert timing is not None and timing["seconds"] > 0 and timing["workers"] == 1
    collect(cfg, run, force=True, progress=False, log=lambda *_: None)
    assert (run.data / "index.json").read_bytes() == first
