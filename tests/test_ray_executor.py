"""Experiments on a local Ray cluster: the same tables and result bytes as the local executor, and a
training task whose worker is killed mid-run is retried and ends identical."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from metadiffuser.config import with_overrides
from metadiffuser.experiments.definitions import Arm, Experiment
from metadiffuser.experiments.jobs import LocalExecutor, RayExecutor, check_graph, run_jobs
from metadiffuser.experiments.runner import plan_experiment, run_experiment
from metadiffuser.presets import make_config

ray = pytest.importorskip("ray")

TINY = Experiment("tiny", "generative", "two arms", (Arm("UDiffuser", {"diffusion.beta": 1.0}), Arm("MetaDiffuser")))


def _base(**extra):
    overrides = {"seeds": (0, 1), "threads": 1, "eval.warm_starts": ("expert",), "eval.episodes_per_task": 1, **extra}
    return with_overrides(make_config("point-robot", "quick"), overrides)


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _bytes(out):
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("results*.json"))} | {"tiny.csv": (out / "tiny.csv").read_bytes()}


def test_the_plan_orders_base_before_the_arms_that_reuse_it(tmp_path):
    jobs, paths = plan_experiment(TINY, _base(), tmp_path)
    check_graph(jobs)
    keys = [j.key for j in jobs]
    assert keys[0] == f"prepare {tmp_path / 'base'}"
    ud_first = next(j for j in jobs if j.kind == "train" and j.run.name == "udiffuser" and j.seed == 1)
    assert ud_first.stage == "pretrain" and f"prepare {tmp_path / 'udiffuser'}" in ud_first.deps
    # the arm copies the base's context model of seed 1, so it waits for the base's pretrain only, not its diffusion
    assert f"train {tmp_path / 'base'} seed 1 pretrain" in ud_first.deps and f"train {tmp_path / 'base'} seed 1 train" not in ud_first.deps
    ud_second = next(j for j in jobs if j.kind == "train" and j.run.name == "udiffuser" and j.seed == 1 and j.stage == "train")
    assert ud_second.deps == (ud_first.key,)
    assert paths["MetaDiffuser"] == tmp_path / "base" / "results.json"
    with pytest.raises(ValueError, match="come later or not at all"):
        check_graph(list(reversed(run_jobs(_base(), tmp_path / "x"))))


def test_ray_gives_the_local_executors_tables_and_results(tmp_path, cluster):
    local, remote = tmp_path / "local", tmp_path / "ray"
    run_experiment(TINY, _base(), local, progress=False, executor=LocalExecutor())
    run_experiment(TINY, _base(), remote, progress=False, executor=RayExecutor())
    a, b = _bytes(local), _bytes(remote)
    assert set(a) == {"base/results.json", "udiffuser/results.json", "tiny.csv"} and a == b


def test_a_killed_training_task_is_retried_and_ends_identical(tmp_path, cluster):
    base = _base(**{"diffusion.steps": 300, "save_every": 25})
    local, remote = tmp_path / "local", tmp_path / "ray"
    run_experiment(TINY, base, local, progress=False, executor=LocalExecutor())
    errors: list[BaseException] = []

    def sweep():
        try:
            run_experiment(TINY, base, remote, progress=False, executor=RayExecutor(max_retries=2))
        except BaseException as e:  # noqa: BLE001 - reported by the test below
            errors.append(e)

    t = threading.Thread(target=sweep)
    t.start()
    state, lock = remote / "base" / "seed_0" / "diffusion.state.json", remote / "base" / "seed_0" / "train.lock"
    deadline = time.time() + 300
    while not state.exists() and time.time() < deadline and t.is_alive():
        time.sleep(0.05)
    assert state.exists(), "the training never saved a state to be killed after"
    os.kill(int(lock.read_text().strip()), signal.SIGKILL)  # the Ray worker holding the stage's lock
    t.join(1800)
    assert not t.is_alive(), "the sweep did not finish after the kill"
    assert not errors, errors
    assert _bytes(local) == _bytes(remote)
