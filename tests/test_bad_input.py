"""Bad input of every kind gets one clear error that names the problem (and the file), before
any work starts; nothing already written is harmed; no file runs code when loaded."""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pytest
import torch

from metadiffuser.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from metadiffuser.cli import main
from metadiffuser.config import config_from_json
from metadiffuser.data.collect import rollout
from metadiffuser.data.episodes import DatasetError, Episode, TaskDataset
from metadiffuser.data.policies import ExpertPolicy, RandomPolicy
from metadiffuser.data.storage import dataset_id, import_minari, load_task_dataset, read_index, save_collection
from metadiffuser.envs import get_family
from metadiffuser.presets import make_config
from metadiffuser.resume import TrainRuntime

FAM = get_family("point-robot")


def _episode(T=5, obs_dim=2, act_dim=2) -> Episode:
    rng = np.random.default_rng(T)
    return Episode(
        rng.standard_normal((T + 1, obs_dim)).astype(np.float32),
        rng.uniform(-1, 1, (T, act_dim)).astype(np.float32),
        rng.standard_normal(T).astype(np.float32),
        np.zeros(T, bool),
        np.eye(1, T, T - 1, dtype=bool)[0],
    )


def _with(**changes) -> Episode:
    ep = _episode()
    for k, v in changes.items():
        v(ep) if callable(v) else setattr(ep, k, v)
    return ep


EPISODE_CASES = {
    "nan observation": (lambda: _with(fix=lambda e: e.observations.__setitem__((2, 0), np.nan)), r"observations contains 1 NaN/inf"),
    "inf reward": (lambda: _with(fix=lambda e: e.rewards.__setitem__(1, np.inf)), r"rewards contains 1 NaN/inf"),
    "wrong observation width": (lambda: _episode(obs_dim=3), r"observations has shape \(6, 3\), expected \(6, 2\)"),
    "wrong action width": (lambda: _episode(act_dim=4), r"actions has shape \(5, 4\), expected \(5, 2\)"),
    "one row too few observations": (lambda: _with(observations=_episode().observations[:-1]), r"observations has shape \(5, 2\)"),
    "integer actions": (lambda: _with(actions=np.zeros((5, 2), dtype=np.int64)), r"actions must be a float array, got int64"),
    "non-bool terminations": (lambda: _with(terminations=np.zeros(5)), r"terminations must be a bool array"),
    "empty episode": (lambda: Episode(np.zeros((1, 2), np.float32), np.zeros((0, 2), np.float32), np.zeros(0, np.float32), np.zeros(0, bool), np.zeros(0, bool)), r"empty episode"),
    "one-step episode": (lambda: _episode(T=1), r"one-step episode"),
}


@pytest.mark.parametrize("case", list(EPISODE_CASES))
def test_bad_episodes_are_named(case):
    make, message = EPISODE_CASES[case]
    ds = TaskDataset(FAM.train_tasks()[0], "expert", [_episode(), make()])
    with pytest.raises(DatasetError, match=message) as info:
        ds.validate(FAM.obs_dim, FAM.act_dim)
    assert "episode 1" in str(info.value)  # which episode


def test_empty_dataset_and_unknown_quality():
    with pytest.raises(DatasetError, match="has no episodes"):
        TaskDataset(FAM.train_tasks()[0], "expert", []).validate(2, 2)
    with pytest.raises(DatasetError, match="unknown data quality 'great'"):
        TaskDataset(FAM.train_tasks()[0], "great", [_episode()]).validate(2, 2)


@pytest.fixture
def collection(tmp_path):
    tasks = FAM.train_tasks()[:2]
    dss = [TaskDataset(t, q, rollout(FAM, t, pol, 2, seed=1)) for t in tasks for q, pol in (("expert", ExpertPolicy(FAM.expert_action)), ("random", RandomPolicy(2)))]
    root = tmp_path / "data"
    save_collection(root, FAM, dss, {"x": 1})
    return root, tasks


def test_dataset_files_problems_are_named(collection):
    root, tasks = collection
    shutil.rmtree(root / dataset_id(FAM.name, tasks[1].index, "random"))
    with pytest.raises(DatasetError, match=r"no Minari dataset at .*task\d\d-random"):
        load_task_dataset(root, FAM, tasks[1], "random")
    with pytest.raises(DatasetError, match="no data for task"):
        load_task_dataset(root, FAM, FAM.test_tasks()[0], "expert")
    with pytest.raises(DatasetError, match="holds data of 'point-robot', not 'point-robot-square'"):
        load_task_dataset(root, get_family("point-robot-square"), tasks[0], "expert")
    index = json.loads((root / "index.json").read_text())
    index["tasks"][str(tasks[0].index)] = [9.0, 9.0]
    (root / "index.json").write_text(json.dumps(index))
    with pytest.raises(DatasetError, match="was collected with params"):
        load_task_dataset(root, FAM, tasks[0], "expert")
    (root / "index.json").write_text("{ not json")
    with pytest.raises(DatasetError, match="index.json is not valid JSON"):
        read_index(root)


def test_missing_collection_says_how_to_make_it(tmp_path):
    with pytest.raises(DatasetError, match="metadiffuser collect --env point-robot"):
        load_task_dataset(tmp_path / "nowhere", FAM, FAM.train_tasks()[0], "expert")


def test_foreign_dataset_with_other_spaces_is_refused(collection, tmp_path):
    pytest.importorskip("mujoco")
    root, tasks = collection
    src = root / dataset_id(FAM.name, tasks[0].index, "expert")
    cheetah = get_family("cheetah-vel")
    with pytest.raises(DatasetError, match=r"cannot be cheetah-vel data: .*observations has shape \(21, 2\), expected \(21, 20\)"):
        import_minari(src, tmp_path / "cv", cheetah, cheetah.train_tasks()[0], "expert")
    assert not (tmp_path / "cv" / "index.json").exists()  # nothing written


def test_failed_collect_keeps_the_previous_collection(collection, monkeypatch):
    root, tasks = collection
    before = load_task_dataset(root, FAM, tasks[0], "expert").episodes[0].observations.copy()
    import metadiffuser.data.storage as storage

    calls = {"n": 0}
    real = storage.write_minari

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError("disk full")
        return real(*a, **k)

    monkeypatch.setattr(storage, "write_minari", flaky)
    dss = [TaskDataset(t, "expert", rollout(FAM, t, RandomPolicy(2), 2, seed=9)) for t in tasks]
    with pytest.raises(OSError, match="disk full"):
        save_collection(root, FAM, dss, {"x": 2})
    after = load_task_dataset(root, FAM, tasks[0], "expert").episodes[0].observations
    assert np.array_equal(before, after) and read_index(root)["settings"] == {"x": 1}
    # a kill between the two renames of the swap leaves <root>.old; the next read puts it back
    root.rename(root.with_name("data.old"))
    assert read_index(root)["settings"] == {"x": 1}


def test_config_problems_are_named():
    with pytest.raises(ValueError, match="unknown env 'point-robbot'; known: .*point-robot"):
        make_config("point-robbot")
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        make_config("point-robot", "fast")
    d = make_config().to_json()
    d["diffusion"]["horizn"] = 8
    with pytest.raises(ValueError, match="unknown config key.*DiffusionConfig: horizn"):
        config_from_json(d)


def test_cli_flag_typo_exits_with_usage_error(tmp_path, capsys):
    assert main(["collect", "--out", str(tmp_path / "r"), "--preset", "quick", "--planner.lamda", "1"]) == 2
    assert "lamda" in capsys.readouterr().err and not (tmp_path / "r").exists()


def test_checkpoint_problems_are_named(tmp_path):
    p = tmp_path / "c.safetensors"
    save_checkpoint(p, {"w": torch.ones(2)}, {"kind": "context", "config_hash": "aaa"})
    with pytest.raises(CheckpointError, match="trained with another config"):
        load_checkpoint(p, "context", "bbb")
    with pytest.raises(CheckpointError, match="holds a 'context' checkpoint, expected 'diffusion'"):
        load_checkpoint(p, "diffusion")
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(p.read_bytes()[:-3])
    with pytest.raises(CheckpointError, match="not a readable safetensors"):
        load_checkpoint(cut, "context")


class _Payload:
    """Unpickling this runs code: it writes a marker file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_a_crafted_pickle_is_refused_without_running(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "seed_0" / "context.safetensors"
    evil.parent.mkdir()
    evil.write_bytes(pickle.dumps({"state": _Payload(marker)}))
    with pytest.raises(CheckpointError, match="not a readable safetensors"):
        load_checkpoint(evil, "context")
    from metadiffuser.envs.shipped_experts import load_actor

    with pytest.raises(CheckpointError):
        load_actor(evil)
    assert not marker.exists()
    pickle.loads(evil.read_bytes())["state"].close()  # the control: unpickling it *does* run the payload
    assert marker.exists()


def test_model_input_problems_are_named():
    from metadiffuser.data.windows import context_windows, plan_windows
    from metadiffuser.diffusion.train import train_diffusion

    with pytest.raises(ValueError, match="planning horizon must be >= 1"):
        plan_windows([_episode()], 0)
    with pytest.raises(ValueError, match="no episode is at least 9 steps long"):
        context_windows([_episode()], 9)
    d = make_config("point-robot", "quick").diffusion
    import dataclasses

    with pytest.raises(ValueError, match=r"beta must be in \[0, 1\]"):
        train_diffusion(dataclasses.replace(d, beta=1.5), None, torch.zeros(1, 1, 4), 2, 2, TrainRuntime(torch.Generator(), torch.device("cpu")))


def test_checkpoint_of_another_config_names_the_fields(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["--preset", "quick", "--out", str(out), "--quiet", "--context.steps", "5", "--diffusion.steps", "5", "--eval.warm_starts", "expert"]
    assert main(["run", *args]) == 0
    from metadiffuser.methods.registry import load_agent
    from metadiffuser.runs import RunDir, load_config

    cfg = load_config(RunDir(out))
    import dataclasses

    other = dataclasses.replace(cfg, diffusion=dataclasses.replace(cfg.diffusion, horizon=8, beta=0.1))
    with pytest.raises(CheckpointError, match=r"differs in diffusion\.beta: checkpoint 0\.3, config 0\.1; diffusion\.horizon: checkpoint 4, config 8"):
        load_agent(other, RunDir(out), 0, torch.device("cpu"))
