"""A training loop stopped part-way and resumed from its state file ends bit-identical to an
uninterrupted one (CPU), and a state from another config is refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from metadiffuser.checkpoint import CheckpointError
from metadiffuser.context.pretrain import pretrain_context
from metadiffuser.data.prepare import Ragged
from metadiffuser.diffusion.train import train_diffusion
from metadiffuser.presets import make_config
from metadiffuser.resume import TrainRuntime

OBS, ACT = 3, 2


class Boom(RuntimeError):
    pass


class StopAt:
    """A TensorBoard stand-in that kills the loop when asked to log a given step."""

    def __init__(self, step: int | None):
        self.step = step

    def add_scalar(self, tag, value, step):
        if step == self.step:
            raise Boom(step)


def _ragged(rng, n, shape):
    return Ragged.from_list([rng.standard_normal((20, *shape)).astype(np.float32) for _ in range(n)])


def _context_run(tmp_path, stop=None, cfg=None):
    rng = np.random.default_rng(0)
    c = cfg or dataclasses.replace(make_config("point-robot", "quick").context, steps=120, h=2)
    windows, trans = _ragged(rng, 4, (c.h, 2 * OBS + ACT + 1)), _ragged(rng, 4, (2 * OBS + ACT + 1,))
    torch.manual_seed(1)
    gen = torch.Generator().manual_seed(5)
    return pretrain_context(c, windows, trans, OBS, ACT, TrainRuntime(gen, torch.device("cpu"), StopAt(stop), False, tmp_path / "ctx.state.safetensors", "hash-a", 50))


def test_context_pretraining_resumes_bit_identical(tmp_path):
    full = _context_run(tmp_path / "full")
    with pytest.raises(Boom):
        _context_run(tmp_path / "cut", stop=100)  # dies in step 100: the state of step 100 survives
    assert (tmp_path / "cut" / "ctx.state.safetensors").exists()
    resumed = _context_run(tmp_path / "cut")
    for (k, a), (_, b) in zip(full.state_dict().items(), resumed.state_dict().items()):
        assert torch.equal(a, b), k


def test_diffusion_training_resumes_bit_identical(tmp_path):
    d = dataclasses.replace(make_config("point-robot", "quick").diffusion, steps=120, horizon=4)
    rng = np.random.default_rng(0)
    plans = _ragged(rng, 3, (4, OBS + ACT))
    z_bank = torch.from_numpy(rng.standard_normal((3, 4, 8)).astype(np.float32))

    def go(sub, stop=None):
        torch.manual_seed(1)
        gen = torch.Generator().manual_seed(5)
        model, _ = train_diffusion(d, plans, z_bank, OBS, ACT, TrainRuntime(gen, torch.device("cpu"), StopAt(stop), False, tmp_path / sub / "s.safetensors", "h", 50))
        return model

    full = go("full")
    with pytest.raises(Boom):
        go("cut", stop=100)
    resumed = go("cut")
    for (k, a), (_, b) in zip(full.state_dict().items(), resumed.state_dict().items()):
        assert torch.equal(a, b), k


def test_state_of_another_config_is_refused(tmp_path):
    with pytest.raises(Boom):
        _context_run(tmp_path, stop=100)
    rng = np.random.default_rng(0)
    c = dataclasses.replace(make_config("point-robot", "quick").context, steps=120, h=2)
    windows, trans = _ragged(rng, 4, (c.h, 2 * OBS + ACT + 1)), _ragged(rng, 4, (2 * OBS + ACT + 1,))
    with pytest.raises(CheckpointError, match="cannot resume"):
        pretrain_context(c, windows, trans, OBS, ACT, TrainRuntime(torch.Generator(), torch.device("cpu"), None, False, tmp_path / "ctx.state.safetensors", "hash-b", 50))


def test_a_stage_runs_in_one_process_at_a_time(tmp_path):
    import multiprocessing as mp

    import pytest

    from metadiffuser.resume import StageBusy, StageLock

    path = tmp_path / "seed_0" / "train.lock"
    with StageLock(path, "train of run"):
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        p = ctx.Process(target=_try_lock, args=(str(path), q))
        p.start()
        p.join(60)
        assert "already running in another process" in q.get(timeout=5)
    with StageLock(path, "train of run"):  # released on exit: the same or another process may take it
        pass
    with pytest.raises(StageBusy):
        with StageLock(path, "x"), StageLock(path, "train of run"):  # a second handle in one process also waits its turn
            pass


def test_cli_reports_a_busy_stage_in_one_line(tmp_path, capsys):
    from metadiffuser.cli import main
    from metadiffuser.resume import StageLock

    out = tmp_path / "run"
    assert main(["collect", "--preset", "quick", "--out", str(out), "--quiet"]) == 0
    with StageLock(out / "seed_0" / "pretrain.lock", "held"):
        assert main(["pretrain", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "error: pretrain of" in err and "already running in another process" in err and "Traceback" not in err


def test_an_evaluation_waits_for_another_process_on_its_seed_and_on_the_results_files(tmp_path):
    """Two processes on one run directory (two `run --seeds s`, or an experiment's job beside a
    hand-run `evaluate`): a seed being evaluated elsewhere and the results files being written
    elsewhere each make this evaluation wait its turn, not fail; the meta-test itself runs while
    the results lock is held."""
    import json

    from metadiffuser import pipeline
    from metadiffuser.config import with_overrides
    from metadiffuser.resume import StageLock
    from metadiffuser.runs import RunDir

    cfg = with_overrides(make_config("point-robot", "quick"), {"seeds": (0,), "threads": 1, "eval.warm_starts": ("expert",), "eval.episodes_per_task": 1})
    run = RunDir(tmp_path / "run")
    pipeline.run_all(cfg, run.root, log=lambda *_: None, progress=False)
    (run.root / "evaluations.json").unlink()  # so seed 0 is meta-tested again
    run.results()[0].unlink()
    held = {
        "the evaluation of seed 0": StageLock(run.seed_dir(0) / "evaluate.lock", "another process's seed 0").__enter__(),
        "the results of": StageLock(run.root / "evaluate.lock", "another process's results").__enter__(),
    }
    log: list[str] = []

    def record(line: str) -> None:
        log.append(line)
        for what, lock in held.items():
            if line.startswith(f"waiting for {what}"):
                lock.__exit__(None, None, None)  # the other process finishes

    records = pipeline.evaluate(cfg, run, log=record, progress=False)
    assert log[0].startswith("waiting for the evaluation of seed 0") and log[1].startswith("[evaluate] seed 0 expert:")
    assert log[2].startswith("waiting for the results of") and len(log) == 3
    assert [r["seed"] for r in json.loads(run.results()[0].read_text())] == [r["seed"] for r in records] == [0]


def _try_lock(path, q):
    from metadiffuser.resume import StageBusy, StageLock

    try:
        with StageLock(path, "train of run"):
            q.put("got it")
    except StageBusy as e:
        q.put(str(e))


class _Clock:
    """`time` for resume.py: 1000 s pass between any two readings, so the seconds a state
    records stand out from the real ones of the process that resumes it."""

    def __init__(self):
        self.now = 0.0

    def time(self) -> float:
        self.now += 1000.0
        return self.now


class _CutWriter(StopAt):
    def close(self):
        pass


def test_train_seconds_count_every_process_a_stage_ran_in(tmp_path, monkeypatch):
    from metadiffuser import resume, runs, stage
    from metadiffuser.checkpoint import read_meta
    from metadiffuser.cli import main
    from metadiffuser.methods.planner_agent import pretrain

    out = tmp_path / "run"
    assert main(["collect", "--preset", "quick", "--out", str(out), "--quiet"]) == 0
    run = runs.RunDir(out)
    cfg = dataclasses.replace(runs.load_config(run), save_every=10)
    state = run.state(0, "context")
    assert resume.saved_seconds(state) == 0.0
    with monkeypatch.context() as m:
        m.setattr(resume, "time", _Clock())
        m.setattr(stage, "tb_writer", lambda path: _CutWriter(50))
        with pytest.raises(Boom):
            pretrain(cfg, run, 0, log=lambda *a: None, progress=False)
    before = resume.saved_seconds(state)
    assert before >= 1000.0  # the first process's (fake) seconds, saved with its state
    pretrain(cfg, run, 0, log=lambda *a: None, progress=False)
    assert not state.exists()
    assert read_meta(run.ckpt(0, "context"))["train_seconds"] >= before  # not only the resuming process's ~1 s
