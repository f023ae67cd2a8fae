"""Published per-seed records carry into a later run's table (experiments/carried.py): seeds a fresh
run folder lacks, and columns `--arms` left out, join it only under the same config hash."""

from __future__ import annotations

import json

import pytest

from metadiffuser.config import with_overrides
from metadiffuser.experiments.carried import read_records, records_path
from metadiffuser.experiments.definitions import Arm, Experiment, select_arms
from metadiffuser.experiments.runner import publish_tables, run_experiment
from metadiffuser.presets import make_config

EXP = Experiment("tiny", "main", "two arms", (Arm("MetaDiffuser"), Arm("lambda=0", {"planner.lam": 0.0}), Arm("Oracle", oracle=True)))
QUIET = lambda *a, **k: None  # noqa: E731


def _cfg(seeds: tuple[int, ...], **extra):
    return with_overrides(make_config("point-robot", "quick"), {"threads": 1, "eval.episodes_per_task": 1, "eval.warm_starts": ("expert",), "seeds": seeds, **extra})


@pytest.fixture(scope="module")
def published(tmp_path_factory):
    """Seed 0 of the tiny table, run and published to a docs folder; the run folder is then gone."""
    root = tmp_path_factory.mktemp("carry")
    out, dest = root / "first", root / "docs"
    rows = run_experiment(EXP, _cfg((0,)), out, log=QUIET, progress=False)
    publish_tables(EXP, "point-robot", out, dest)
    return dest, rows


def test_a_fresh_run_adds_its_seed_to_the_published_ones(published, tmp_path):
    dest, first = published
    log: list[str] = []
    rows = run_experiment(EXP, _cfg((1,)), tmp_path / "second", log=log.append, progress=False, carry=dest)
    assert [r["seeds"] for r in rows] == [2, 2, 2]
    recs = json.loads((tmp_path / "second" / "tiny.records.json").read_text())["columns"]["MetaDiffuser"]["records"]
    seed0 = read_records(records_path(dest, "tiny", "point-robot"), "point-robot")["MetaDiffuser"].records[0]
    assert [r["seed"] for r in recs] == [0, 1] and recs[0] == seed0 and seed0["mean_return"] == first[0]["mean_return"]
    assert rows[0]["mean_return"] == pytest.approx((recs[0]["mean_return"] + recs[1]["mean_return"]) / 2)
    assert any("MetaDiffuser: seeds [0] carried" in line for line in log)
    md = (tmp_path / "second" / "tiny.md").read_text()
    assert "Carried from" in md and "MetaDiffuser seeds [0] (code `" in md


def test_records_of_another_config_are_not_carried_and_the_log_says_why(published, tmp_path):
    dest, _ = published
    log: list[str] = []
    rows = run_experiment(EXP, _cfg((1,), **{"planner.omega": 3.0}), tmp_path / "other", log=log.append, progress=False, carry=dest)
    assert [r["seeds"] for r in rows] == [1, 1, 1]
    assert any("not carried" in line and "MetaDiffuser" in line for line in log)
    assert "Carried from" not in (tmp_path / "other" / "tiny.md").read_text()


def test_a_column_left_out_with_arms_comes_from_the_records_alone(published, tmp_path):
    dest, first = published
    only = select_arms(EXP, ("MetaDiffuser",))
    rows = run_experiment(only, _cfg((0,)), tmp_path / "only", log=QUIET, progress=False, carry=dest)
    assert [r["column"] for r in rows] == ["MetaDiffuser", "lambda=0", "Oracle"]
    assert rows[1]["mean_return"] == first[1]["mean_return"] and rows[1]["seeds"] == 1
    md = (tmp_path / "only" / "tiny.md").read_text()
    assert "Left out of this run" not in md and "lambda=0 seeds [0]" in md
    assert not (tmp_path / "only" / "base" / "results-lambda0.json").exists()  # not evaluated, carried


def test_a_records_file_of_another_env_or_broken_is_refused_by_name(published, tmp_path):
    dest, _ = published
    path = records_path(dest, "tiny", "point-robot")
    with pytest.raises(ValueError, match="for env 'point-robot', not format 1 for 'cheetah-vel'"):
        read_records(path, "cheetah-vel")
    bad = tmp_path / "records" / "tiny-point-robot.json"
    bad.parent.mkdir()
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        read_records(bad, "point-robot")
    assert read_records(tmp_path / "absent.json", "point-robot") == {}


def test_the_cli_publishes_records_and_carries_them_into_a_table_of_one_arm(tmp_path, capsys):
    from metadiffuser.cli import main

    flags = ["--env", "point-robot", "--preset", "quick", "--quiet", "--threads", "1", "--eval.warm_starts", "expert", "--eval.episodes_per_task", "1"]
    docs = tmp_path / "docs"
    assert main(["experiment", "dual-guide", *flags, "--seeds", "0", "--out", str(tmp_path / "a"), "--publish", str(docs)]) == 0
    assert (docs / "records" / "dual-guide-point-robot.json").exists()
    capsys.readouterr()
    assert main(["experiment", "dual-guide", *flags, "--seeds", "1", "--out", str(tmp_path / "b"), "--carry", str(docs), "--arms", "lambda=0"]) == 0
    md = (tmp_path / "b" / "dual-guide.md").read_text()
    assert "| lambda=0 | 2 |" in md and "| lambda=2 | 1 |" in md and "lambda=2 seeds [0]" in md
