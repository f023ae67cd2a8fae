"""The experiment runner on Point-Robot with the quick preset: arms reuse runs, tables carry
the paper's numbers, and an experiment rerun recomputes nothing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from metadiffuser.cli import main
from metadiffuser.config import with_overrides
from metadiffuser.experiments.definitions import EXPERIMENTS, get_experiment
from metadiffuser.experiments.paper_tables import PAPER, paper_fraction
from metadiffuser.presets import make_config

FAST = ["--preset", "quick", "--quiet", "--threads", "1", "--eval.warm_starts", "expert", "--eval.episodes_per_task", "1"]


def test_overrides_and_definitions():
    cfg = with_overrides(make_config("point-robot", "quick"), {"planner.lam": 2.0, "seeds": (0, 1)})
    assert cfg.planner.lam == 2.0 and cfg.seeds == (0, 1)
    with pytest.raises(ValueError, match="unknown config key 'planner.lamda'"):
        with_overrides(cfg, {"planner.lamda": 1})
    with pytest.raises(ValueError, match="unknown experiment"):
        get_experiment("everything")
    for exp in EXPERIMENTS.values():
        assert exp.table in PAPER and len({a.slug for a in exp.arms}) == len(exp.arms)
        columns = {a.column for a in exp.arms}
        for claim in exp.claims:
            assert set(claim.a) | set(claim.b) <= columns, (exp.name, claim)
    from metadiffuser.experiments.definitions import Claim

    assert Claim("above", ("A",), ("B",)).check({"A": -4.0, "B": -5.0}) == (True, "-4.000 vs -5.000")
    assert not Claim("above", ("A",), ("B",)).check({"A": -6.0, "B": -5.0})[0]
    drop = Claim("drops-more", ("P e", "P r"), ("M e", "M r"))
    assert drop.check({"P e": -4.7, "P r": -21.4, "M e": -4.1, "M r": -4.3})[0]
    assert not drop.check({"P e": -4.7, "P r": -4.8, "M e": -4.1, "M r": -4.3})[0]
    assert paper_fraction("main", "cheetah-vel", "MetaDiffuser") == pytest.approx(32.4 / 45.9)


def test_a_finished_run_with_other_evaluation_settings_becomes_a_tagged_evaluation(tmp_path):
    from metadiffuser.experiments.jobs import run_jobs, settings_tag, split_evaluation

    stored = make_config("point-robot", "quick")
    root = tmp_path / "run"
    root.mkdir()
    (root / "config.json").write_text(json.dumps(stored.to_json()))
    ddim = with_overrides(stored, {"planner.solver": "ddim", "planner.sample_steps": 10, "eval.warm_starts": ("expert",), "seeds": (0, 1)})
    train_cfg, tag = split_evaluation(ddim, root)
    assert tag == "sample_steps-10.solver-ddim.warm_starts-expert"
    assert train_cfg.planner == stored.planner and train_cfg.eval == stored.eval and train_cfg.seeds == (0, 1)
    jobs = run_jobs(ddim, root)
    assert [j.kind for j in jobs] == ["prepare", *["train"] * 4, *["evaluate"] * 3] and all(j.tag == tag and j.cfg == ddim for j in jobs[-3:])
    assert [(j.seed, j.stage) for j in jobs[1:-3]] == [(0, "pretrain"), (0, "train"), (1, "pretrain"), (1, "train")]  # one job per stage
    assert all(j.cfg == train_cfg for j in jobs[:-3])
    # each seed is evaluated as soon as it is trained; the last job gathers them into the results file
    assert [(j.seed, j.deps) for j in jobs[-3:-1]] == [(0, (jobs[2].key,)), (1, (jobs[4].key,))]
    assert jobs[-1].seed is None and jobs[-1].deps == (jobs[-3].key, jobs[-2].key)
    assert split_evaluation(with_overrides(stored, {"seeds": (3,)}), root)[1] == ""  # same settings: untagged
    other = with_overrides(ddim, {"diffusion.steps": 7})  # trains something else: no tag, the config guard will refuse it
    assert split_evaluation(other, root) == (other, "")
    assert split_evaluation(ddim, tmp_path / "new") == (ddim, "")  # a new directory takes the config as it is
    long = settings_tag(stored, with_overrides(stored, {"planner.omega": 3.5, "planner.lam": 0.25, "planner.guide_scale": 4.0, "planner.n_candidates": 9, "planner.t_stopgrad": 1}))
    assert len(long) <= 60 and long.startswith("guide_scale-4.0.lam-0.25") and all(c.isalnum() or c in "._+-" for c in long)


def test_eval_only_and_training_arms_run_once(tmp_path, capsys):
    out = tmp_path / "exp"
    assert main(["experiment", "dual-guide", "--out", str(out), *FAST]) == 0
    table = (out / "dual-guide.md").read_text()
    assert "| lambda=0 |" in table and "| lambda=2 |" in table and "paper_fraction" in table
    assert (out / "base" / "results-lambda2.json").exists() and (out / "dual-guide.png").stat().st_size > 1000
    capsys.readouterr()
    # an arm that trains: its own run dir, reusing the base run's data and context model
    assert main(["experiment", "generative", "--out", str(out), *FAST]) == 0
    log = capsys.readouterr().out
    assert "[reuse] datasets" in log and "[reuse] context model" in log and "| UDiffuser |" in log and "| CVAE-Planner |" in log
    import json

    assert json.loads((out / "cvae-planner" / "results.json").read_text())[0]["method"] == "cvae-planner"
    # rerun: nothing is recomputed
    assert main(["experiment", "generative", "--out", str(out), *FAST]) == 0
    log = capsys.readouterr().out
    work = [line for line in log.splitlines() if line.startswith(("[train]", "[pretrain]", "[evaluate]", "[collect]")) and "skipping" not in line]
    assert not work, work
    # other planner settings: the finished runs are evaluated again under a tag named for them; nothing
    # is trained, the runs' own configs and results stay as they were
    assert main(["experiment", "generative", "--out", str(out), *FAST, "--planner.solver", "ddim", "--planner.sample-steps", "3"]) == 0
    log = capsys.readouterr().out
    work = [line for line in log.splitlines() if line.startswith(("[train]", "[pretrain]", "[collect]")) and "skipping" not in line]
    assert not work, work
    for arm in ("base", "udiffuser", "cvae-planner"):
        recs = json.loads((out / arm / "results-sample_steps-3.solver-ddim.json").read_text())
        assert {(r["planner"]["solver"], r["planner"]["sample_steps"]) for r in recs} == {("ddim", 3)}
        assert json.loads((out / arm / "config.json").read_text())["planner"]["solver"] == "ddpm"
        assert {r["planner"]["solver"] for r in json.loads((out / arm / "results.json").read_text())} == {"ddpm"}
    md = (out / "generative.md").read_text()
    assert "| UDiffuser |" in md and "settings other than the preset's: sample_steps 3, solver ddim, warm_starts expert." in md
    # Ours+GT: the goal itself is the context, in training and at test time
    assert main(["experiment", "representation", "--out", str(out), *FAST]) == 0
    assert "| Ours+GT |" in (out / "representation.md").read_text()
    import torch

    from metadiffuser.data.storage import load_datasets
    from metadiffuser.methods.registry import load_agent
    from metadiffuser.runs import RunDir, family_of, load_config

    run = RunDir(out / "ours-gt")
    cfg = load_config(run)
    family = family_of(cfg)
    agent = load_agent(cfg, run, 0, torch.device("cpu"))
    warm = load_datasets(run.data, family, family.test_tasks(), "random")
    z = agent.contexts(warm, torch.Generator())
    goals = torch.from_numpy(np.stack([t.params for t in family.test_tasks()]).astype(np.float32))
    assert torch.equal(z[:, :2], goals) and z[:, 2:].abs().sum() == 0
    assert "| Ours+CORRO |" in (out / "representation.md").read_text() and "| CORRO |" in (out / "representation.md").read_text()
    # rows of a warm-start quality that was not evaluated are left out, not failed
    assert main(["experiment", "warm-start", "--out", str(out), *FAST]) == 0
    ws = (out / "warm-start.md").read_text()
    assert "| Prompt-DT expert |" in ws and "| MetaDiffuser expert |" in ws and "| CORRO expert |" in ws and "random |" not in ws
    assert load_config(RunDir(out / "ours-corro")).context.encoder == "corro"


def test_prompt_dt_run_serves_main_and_warm_start(tmp_path, capsys):
    import json

    out = tmp_path / "exp"
    flags = [*FAST[:-4], "--eval.episodes_per_task", "1"]  # all three warm-start qualities
    assert main(["experiment", "main", "--out", str(out), *flags]) == 0
    assert main(["experiment", "warm-start", "--out", str(out), *flags]) == 0
    log = capsys.readouterr().out
    assert log.count("[train] prompt-dt seed 0") == 1 and log.count("[train] corro seed 0") == 1  # one run serves both tables
    table = (out / "warm-start.md").read_text()
    for row in ("Prompt-DT expert", "Prompt-DT random", "MetaDiffuser medium", "CORRO medium"):
        assert f"| {row} |" in table
    recs = json.loads((out / "prompt-dt" / "results.json").read_text())
    assert {r["method"] for r in recs} == {"prompt-dt"} and {r["warm_start"] for r in recs} == {"expert", "medium", "random"}
    main_md = (out / "main.md").read_text()
    assert "| Prompt-DT |" in main_md and "| FOCAL |" in main_md and "| CORRO |" in main_md and "Not implemented" not in main_md
    assert "MetaDiffuser >= FOCAL: " in main_md and "CORRO >= FOCAL: " in main_md
    assert {r["method"] for r in json.loads((out / "focal" / "results.json").read_text())} == {"focal"}
    assert "MetaDiffuser >= Prompt-DT: " in (out / "main.md").read_text()
    assert "Prompt-DT expert -> Prompt-DT random loses more than" in table


@pytest.mark.parametrize("name", ["context-drop", "diffusion-steps", "guidance-weight", "history", "train-data"])
def test_remaining_experiments_run_quick(tmp_path, name):
    out = tmp_path / "exp"
    assert main(["experiment", name, "--out", str(out), *FAST, "--diffusion.n_steps", "5"]) == 0
    exp = get_experiment(name)
    text = (out / f"{name}.md").read_text()
    for arm in exp.arms:
        assert f"| {arm.column} |" in text
    rows = (out / f"{name}.csv").read_text().strip().splitlines()
    assert len(rows) == len(exp.arms) + 1


def test_tables_carry_the_code_revision_and_a_config_hash_that_ignores_runtime_keys(tmp_path):
    """A published table names the commit that made it (+dirty when the tree had changes) and a hash
    of the settings; the hash moves with a setting and not with threads or seeds."""
    import subprocess

    from metadiffuser.config import with_overrides
    from metadiffuser.presets import make_config
    from metadiffuser.provenance import code_revision, config_hash, provenance_line

    cfg = make_config("point-robot", "quick")
    assert config_hash(cfg) == config_hash(with_overrides(cfg, {"threads": 2, "seeds": (5,)}))
    assert config_hash(cfg) != config_hash(with_overrides(cfg, {"planner.lam": cfg.planner.lam + 1.0}))
    assert config_hash(cfg) in provenance_line(cfg)
    assert "not a git checkout" in code_revision(tmp_path)
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "a.py").write_text("x = 1\n")
    git = ["git", "-C", str(tmp_path), "-c", "user.email=t@t", "-c", "user.name=t"]
    subprocess.run([*git, "add", "a.py"], check=True)
    subprocess.run([*git, "commit", "-qm", "c"], check=True)
    rev = code_revision(tmp_path)
    assert len(rev) == 12 and "+" not in rev
    (tmp_path / "a.py").write_text("x = 2\n")
    assert code_revision(tmp_path) == rev + "+dirty"


def test_markdown_tables_show_a_missing_paper_number_as_a_dash():
    from metadiffuser.evaluation.report import markdown_table

    text = markdown_table([{"column": "CORRO medium", "mean_return": -10.76, "paper_return": float("nan")}], ["column", "mean_return", "paper_return"])
    assert text.splitlines()[-1] == "| CORRO medium | -10.760 | - |"


def test_a_bench_table_prints_and_publishes_the_same_rows_as_csv_and_markdown(tmp_path, capsys):
    import csv

    from metadiffuser.evaluation.report import print_table

    rows = [{"task": 0, "return": 321.48}, {"task": 6, "return": 307.59}]
    print_table("| table |", rows, None, "t")  # no prefix: printed only
    assert capsys.readouterr().out == "| table |\n" and not list(tmp_path.iterdir())
    print_table("| table |", rows, tmp_path / "sub" / "falls", "Falls")
    with (tmp_path / "sub" / "falls.csv").open(newline="") as f:
        assert [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)] == rows
    assert (tmp_path / "sub" / "falls.md").read_text() == "# Falls\n\n| table |\n"


def test_publish_copies_the_tables_under_experiment_env_names_and_names_a_missing_table(tmp_path):
    import pytest

    from metadiffuser.experiments.definitions import get_experiment
    from metadiffuser.experiments.runner import publish_tables

    exp = get_experiment("main")
    out, dest = tmp_path / "exp", tmp_path / "docs" / "results"
    out.mkdir()
    with pytest.raises(FileNotFoundError, match="main.md"):
        publish_tables(exp, "point-robot", out, dest)
    (out / "main.md").write_text("# table\n")
    (out / "main.csv").write_text("column\nMetaDiffuser\n")
    with pytest.raises(FileNotFoundError, match="main.records.json"):
        publish_tables(exp, "point-robot", out, dest)
    assert not dest.exists() or not any(dest.iterdir())  # nothing published until every file is there
    (out / "main.records.json").write_text("{}")
    paths = publish_tables(exp, "point-robot", out, dest)
    assert [p.relative_to(dest).as_posix() for p in paths] == ["main-point-robot.md", "main-point-robot.csv", "records/main-point-robot.json"]
    assert (dest / "main-point-robot.csv").read_text() == "column\nMetaDiffuser\n"


def test_arm_seeds_give_the_trained_arms_fewer_seeds_than_the_base():
    """--arm-seeds: baselines train (and are evaluated) on their own seeds, the base run on --seeds."""
    from pathlib import Path

    from metadiffuser.experiments.definitions import Arm, Experiment
    from metadiffuser.experiments.jobs import check_graph
    from metadiffuser.experiments.runner import plan_experiment

    exp = Experiment("tiny", "generative", "two arms", (Arm("UDiffuser", {"diffusion.beta": 1.0}), Arm("lambda 0", {"planner.lam": 0.0}), Arm("MetaDiffuser")))
    base = with_overrides(make_config("point-robot", "quick"), {"seeds": (0, 1, 2)})
    jobs, _ = plan_experiment(exp, base, Path("out"), arm_seeds=(0,))
    check_graph(jobs)
    trains = {(j.run.name, j.seed) for j in jobs if j.kind == "train"}
    assert trains == {("base", 0), ("base", 1), ("base", 2), ("udiffuser", 0)}
    assert [j.stage for j in jobs if j.kind == "train" and j.run.name == "udiffuser"] == ["pretrain", "train"]
    evals = {j.run.name + (f":{j.tag}" if j.tag else ""): j.cfg.seeds for j in jobs if j.kind == "evaluate" and j.seed is None}
    assert {(j.run.name, j.seed) for j in jobs if j.kind == "evaluate" and j.seed is not None and not j.tag} == {("base", 0), ("base", 1), ("base", 2), ("udiffuser", 0)}
    assert evals["udiffuser"] == (0,) and evals["base"] == (0, 1, 2) and all(s == (0, 1, 2) for k, s in evals.items() if k.startswith("base:"))
    with pytest.raises(ValueError, match="must be among --seeds"):
        plan_experiment(exp, base, Path("out"), arm_seeds=(3,))


def test_an_experiment_without_the_base_arm_trains_only_the_base_context():
    """--arms UDiffuser: the base run's data and context model (which the arm copies) are made, its
    planner is neither trained nor evaluated, and the Oracle's row reads the arm's results."""
    from pathlib import Path

    from metadiffuser.experiments.definitions import get_experiment, select_arms
    from metadiffuser.experiments.jobs import check_graph
    from metadiffuser.experiments.runner import plan_experiment

    base = with_overrides(make_config("point-robot", "quick"), {"seeds": (0, 1)})
    out = Path("out")
    jobs, paths = plan_experiment(select_arms(get_experiment("generative"), ("UDiffuser",)), base, out)
    check_graph(jobs)
    assert {(j.run.name, j.seed, j.stage) for j in jobs if j.kind == "train" and j.run.name == "base"} == {("base", 0, "pretrain"), ("base", 1, "pretrain")}
    assert not [j for j in jobs if j.kind == "evaluate" and j.run.name == "base"]
    assert paths["UDiffuser"].parent == out / "udiffuser"
    jobs, paths = plan_experiment(select_arms(get_experiment("main"), ("FOCAL",)), base, out)
    assert not [j for j in jobs if j.run.name == "base" and (j.kind == "evaluate" or j.stage == "train")]
    assert paths["Oracle"] == paths["FOCAL"] and paths["FOCAL"].parent == out / "focal"
    # with the base's own arm selected, the base is trained and the Oracle reads its results as before
    jobs, paths = plan_experiment(select_arms(get_experiment("main"), ("FOCAL", "MetaDiffuser")), base, out)
    assert ("base", 0, "train") in {(j.run.name, j.seed, j.stage) for j in jobs if j.kind == "train"}
    assert paths["Oracle"] == paths["MetaDiffuser"] and paths["MetaDiffuser"].parent == out / "base"


def test_select_arms_keeps_the_named_columns_and_the_oracle():
    """--arms: a column or its first word selects arms; a name that is no column is an error naming the columns."""
    from metadiffuser.experiments.definitions import get_experiment, select_arms

    ws = select_arms(get_experiment("warm-start"), ("MetaDiffuser", "Prompt-DT"))
    assert [a.column for a in ws.arms] == [f"{m} {q}" for m in ("Prompt-DT", "MetaDiffuser") for q in ("expert", "medium", "random")]
    main = select_arms(get_experiment("main"), ("FOCAL",))
    assert [a.column for a in main.arms] == ["FOCAL", "Oracle"]
    assert main.left_out == ("CVAE-Planner", "CORRO", "Prompt-DT", "MetaDiffuser")
    assert [a.column for a in select_arms(get_experiment("warm-start"), ("CORRO medium",)).arms] == ["CORRO medium"]
    with pytest.raises(ValueError, match="'Focal': not a column of main; its columns: FOCAL, CVAE-Planner"):
        select_arms(get_experiment("main"), ("Focal",))


def test_seeds_evaluated_as_jobs_of_their_own_give_the_results_of_one_evaluation(tmp_path):
    """evaluate <run> seed s fills the evaluation cache only; the gathering job's results.json is the
    one a single `pipeline.evaluate` of every seed writes, byte for byte."""
    from metadiffuser import pipeline
    from metadiffuser.experiments.jobs import execute, run_jobs
    from metadiffuser.runs import RunDir

    cfg = with_overrides(make_config("point-robot", "quick"), {"seeds": (0, 1), "threads": 1, "eval.warm_starts": ("expert",), "eval.episodes_per_task": 1})
    run = RunDir(tmp_path / "run")
    jobs = run_jobs(cfg, run.root)
    for job in jobs[:-1]:
        execute(job, log=lambda *_: None, progress=False)
    assert not run.results()[0].exists() and len(json.loads((run.root / "evaluations.json").read_text())["entries"]) == 2
    log: list[str] = []
    execute(jobs[-1], log=log.append, progress=False)
    assert sum("kept from an earlier evaluation" in line for line in log) == 2  # the gather evaluates nothing itself
    gathered = run.results()[0].read_bytes()
    (run.root / "evaluations.json").unlink()
    run.results()[0].unlink()
    pipeline.evaluate(cfg, run, log=lambda *_: None, progress=False)
    assert run.results()[0].read_bytes() == gathered


def test_a_table_made_with_fewer_seeds_keeps_the_other_cached_seeds(tmp_path):
    """A rerun with fewer seeds under a new results tag (here: fewer warm starts than the run's own)
    tabulates every seed whose evaluation with those settings is cached, not only the ones asked for;
    a setting nobody evaluated yet gives the seeds asked for alone."""
    from metadiffuser.experiments.definitions import Arm, Experiment
    from metadiffuser.experiments.runner import run_experiment

    exp = Experiment("tiny", "main", "one arm", (Arm("MetaDiffuser"),))
    cfg = with_overrides(make_config("point-robot", "quick"), {"threads": 1, "eval.episodes_per_task": 1, "eval.warm_starts": ("expert", "random"), "seeds": (0, 1)})
    out = tmp_path / "exp"
    quiet = lambda *a, **k: None  # noqa: E731
    assert run_experiment(exp, cfg, out, log=quiet, progress=False)[0]["seeds"] == 2
    (out / "base" / "seed_5").mkdir()  # a seed folder with nothing evaluated is not a cached seed
    fewer = with_overrides(cfg, {"eval.warm_starts": ("expert",), "seeds": (0,)})
    row = run_experiment(exp, fewer, out, log=quiet, progress=False)[0]
    tagged = out / "base" / "results-warm_starts-expert.json"
    assert row["seeds"] == 2 and sorted(r["seed"] for r in json.loads(tagged.read_text())) == [0, 1]
    new = with_overrides(fewer, {"planner.lam": 2.0})  # not evaluated before: seed 0 is evaluated, alone
    assert run_experiment(exp, new, out, log=quiet, progress=False)[0]["seeds"] == 1
