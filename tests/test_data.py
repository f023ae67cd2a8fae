"""Normalisers, window sampling, datasets on disk and their validation."""

import numpy as np
import pytest
import torch

from metadiffuser.data.collect import rollout
from metadiffuser.data.episodes import DatasetError, Episode, TaskDataset
from metadiffuser.data.normalizer import Normalizer
from metadiffuser.data.policies import ExpertPolicy, RandomPolicy
from metadiffuser.data.prepare import Ragged
from metadiffuser.data.storage import dataset_id, load_task_dataset, save_collection
from metadiffuser.data.windows import context_windows, plan_windows
from metadiffuser.envs import get_family


def test_normalizer_roundtrip_and_zero_std():
    x = np.random.default_rng(0).normal(3.0, 2.0, size=(1000, 3))
    x[:, 2] = 5.0  # a constant dimension
    n = Normalizer.fit(x)
    y = n.normalize(x)
    assert np.allclose(y[:, :2].mean(0), 0, atol=1e-5) and np.allclose(y[:, :2].std(0), 1, atol=1e-4)
    assert np.all(np.isfinite(y)) and np.allclose(y[:, 2], 0)
    assert np.allclose(n.unnormalize(y), x, atol=1e-4)
    t = torch.from_numpy(x).float()
    assert torch.allclose(n.unnormalize(n.normalize(t)), t, atol=1e-4)
    with pytest.raises(ValueError, match="NaN"):
        Normalizer(np.array([np.nan]), np.array([1.0]))


def _episode(T, offset=0.0):
    obs = np.arange((T + 1) * 2, dtype=np.float32).reshape(T + 1, 2) + offset
    return Episode(obs, -obs[:-1] * 0.5, np.arange(T, dtype=np.float32), np.zeros(T, bool), np.eye(1, T, T - 1, dtype=bool)[0])


def test_plan_windows_stay_inside_episodes():
    eps = [_episode(6), _episode(3, offset=1000)]
    w = plan_windows(eps, 4)
    assert w.shape == (3 + 0, 4, 4)  # 6-4+1 windows from the first, none from the 3-step episode
    assert np.array_equal(w[1, :, :2], eps[0].observations[1:5])
    assert np.array_equal(w[1, :, 2:], eps[0].actions[1:5])
    with pytest.raises(ValueError, match="at least 8 steps"):
        plan_windows(eps, 8)


def test_terminated_episodes_continue_into_their_absorbing_state():
    """A fallen Hopper's episode gives a window from every step; past the end the terminal state is
    held with zero actions. A truncated episode of the same length gives none past its end."""
    ep = _episode(3)
    ep.terminations[-1], ep.truncations[-1] = True, False
    w = plan_windows([ep], 4)
    assert w.shape == (3, 4, 4)
    assert np.array_equal(w[0, :3, :2], ep.observations[:3]) and np.array_equal(w[0, :3, 2:], ep.actions)
    assert np.array_equal(w[0, 3, :2], ep.observations[3]) and np.all(w[0, 3, 2:] == 0)
    assert np.array_equal(w[2, 0, :2], ep.observations[2]) and np.array_equal(w[2, 0, 2:], ep.actions[2])
    assert all(np.array_equal(w[2, k, :2], ep.observations[3]) for k in (1, 2, 3))
    long = _episode(6)
    long.terminations[-1], long.truncations[-1] = True, False
    assert plan_windows([long], 4).shape[0] == 6  # 3 inside + 3 running into the end
    assert plan_windows([_episode(6)], 4).shape[0] == 3  # truncated: inside only


def test_terminated_episodes_teach_the_models_their_absorbing_rows():
    """R and P's targets hold, per terminated episode, H - 1 rows (s_T, 0, r = 0, s_T): what plan
    windows continue it with, so a falling plan scores no further reward. Truncated: none."""
    from metadiffuser.data.normalizer import TrajectoryNormalizers
    from metadiffuser.data.prepare import context_arrays
    from metadiffuser.data.windows import absorbing_transitions
    from metadiffuser.envs.base import Task

    ep, cut = _episode(5), _episode(5, offset=100)
    ep.terminations[-1], ep.truncations[-1] = True, False
    rows = absorbing_transitions(ep, 3)
    assert rows.shape == (3, 2 + 2 + 1 + 2)
    assert np.array_equal(rows[:, :2], np.repeat(ep.observations[-1:], 3, 0)) and np.array_equal(rows[:, 5:], rows[:, :2])
    assert np.all(rows[:, 2:5] == 0) and absorbing_transitions(cut, 3).shape == (0, 7)
    ident = TrajectoryNormalizers(Normalizer(np.zeros(2), np.ones(2)), Normalizer(np.zeros(2), np.ones(2)), Normalizer(np.zeros(1), np.ones(1)))
    task = Task("toy", 0, np.zeros(1))
    _, trans = context_arrays([[TaskDataset(task, "expert", [ep, cut])]], ident, 2, 2, 2, absorbing=3)
    assert trans.group(0).shape == (5 + 5 + 3, 7)
    assert np.array_equal(trans.group(0)[-3:].numpy(), rows)


def test_windows_cut_when_sampled_match_the_materialised_ones_draw_for_draw():
    """plan_arrays / context_arrays hold each row once and cut windows at sampling time; every
    sample and every group must equal what Ragged over the materialised windows gives with the same
    generator, so runs and their seeds stay as they were (terminated, truncated and short episodes)."""
    from metadiffuser.data.normalizer import TrajectoryNormalizers
    from metadiffuser.data.prepare import Windows, context_arrays, normalize_plans, normalize_transitions, plan_arrays
    from metadiffuser.envs.base import Task

    norms = TrajectoryNormalizers(Normalizer(np.full(2, 3.0), np.full(2, 7.0)), Normalizer(np.full(2, -1.0), np.full(2, 2.0)), Normalizer(np.ones(1), np.full(1, 4.0)))
    fell = _episode(7, offset=50)
    fell.terminations[-1], fell.truncations[-1] = True, False
    tasks = [
        TaskDataset(Task("toy", 0, np.zeros(1)), "expert", [_episode(9), fell, _episode(2, offset=300), _episode(2, offset=400)]),
        TaskDataset(Task("toy", 1, np.ones(1)), "expert", [_episode(12, offset=900)]),
    ]
    H, h = 4, 3
    plans = plan_arrays(tasks, norms, H, 2)
    dense = Ragged.from_list([normalize_plans(plan_windows(ds.episodes, H), norms, 2) for ds in tasks])
    wins, _ = context_arrays([[ds] for ds in tasks], norms, h, 2, 2)
    dense_wins = Ragged.from_list([normalize_transitions(context_windows(ds.episodes, h), norms, 2, 2) for ds in tasks])
    for lazy, full, length in ((plans, dense, H), (wins, dense_wins, h)):
        assert isinstance(lazy, Windows) and torch.equal(lazy.counts, full.counts)
        assert len(lazy.rows) < len(full.flat) * length  # each row once, not once per window
        for i in range(2):
            assert torch.equal(lazy.group(i), full.group(i))
        which = torch.tensor([1, 0, 0, 1, 1])
        a = lazy.sample(which, 6, torch.Generator().manual_seed(3))
        b = full.sample(which, 6, torch.Generator().manual_seed(3))
        assert a.shape == (5, 6, length, full.flat.shape[-1]) and torch.equal(a, b)


def test_context_windows_are_consecutive_transitions():
    ep = _episode(5)
    w = context_windows([ep], 2)
    assert w.shape == (4, 2, 2 + 2 + 1 + 2)
    s, a, r, s2 = w[..., :2], w[..., 2:4], w[..., 4], w[..., 5:]
    assert np.array_equal(s2[:, 0], s[:, 1])  # s' of one row is s of the next
    assert np.array_equal(r[2], ep.rewards[2:4]) and np.array_equal(a[0], ep.actions[:2])


def test_short_episodes_are_joined_for_context_windows():
    eps = [_episode(2), _episode(2, offset=100), _episode(5, offset=1000)]
    w = context_windows(eps, 3)
    # the two 2-step episodes join into one 4-step run (2 windows); the 5-step one gives 3
    assert w.shape[0] == 2 + 3
    rows = np.concatenate([w[0], w[1][-1:]])
    assert np.array_equal(rows[:2, :2], eps[0].observations[:2]) and np.array_equal(rows[2:, :2], eps[1].observations[:2])
    assert np.array_equal(w[2, :, :2], eps[2].observations[:3])
    assert context_windows(eps, 9).shape[0] == 1  # all three joined: 9 transitions
    with pytest.raises(ValueError, match="at least 10 steps"):
        context_windows(eps, 10)


def test_ragged_sampling_picks_rows_of_the_right_task():
    r = Ragged.from_list([np.zeros((3, 2)), np.ones((5, 2)), np.full((1, 2), 2.0)])
    s = r.sample(torch.tensor([2, 0, 1, 1]), 50, torch.Generator().manual_seed(0))
    assert s.shape == (4, 50, 2)
    assert torch.equal(s[:, :, 0].mean(1), torch.tensor([2.0, 0.0, 1.0, 1.0], dtype=s.dtype))
    assert r.group(1).shape == (5, 2) and r.group(1).eq(1).all() and r.group(2).eq(2).all()


def test_minari_roundtrip_and_validation(tmp_path):
    fam = get_family("point-robot")
    tasks = fam.train_tasks()[:2]
    dss = [TaskDataset(t, "expert", rollout(fam, t, ExpertPolicy(fam.expert_action), 3, seed=1)) for t in tasks]
    dss += [TaskDataset(t, "random", rollout(fam, t, RandomPolicy(2), 2, seed=2)) for t in tasks]
    save_collection(tmp_path, fam, dss, {"x": 1})
    back = load_task_dataset(tmp_path, fam, tasks[1], "expert")
    assert len(back.episodes) == 3
    assert np.allclose(back.episodes[0].observations, dss[1].episodes[0].observations)
    assert back.mean_return == pytest.approx(dss[1].mean_return, rel=1e-5)
    # the files are a standard Minari dataset
    import minari

    m = minari.MinariDataset(str(tmp_path / dataset_id(fam.name, tasks[0].index, "random") / "data"))
    assert m.total_episodes == 2 and m.total_steps == 40
    with pytest.raises(DatasetError, match="no data for task"):
        load_task_dataset(tmp_path, fam, fam.test_tasks()[0], "expert")
    with pytest.raises(DatasetError, match="collect"):
        load_task_dataset(tmp_path / "nowhere", fam, tasks[0], "expert")
    with pytest.raises(DatasetError, match="unknown data quality"):
        load_task_dataset(tmp_path, fam, tasks[0], "great")


def test_mixture_policy_mixes_at_the_given_rate():
    from metadiffuser.data.policies import MixturePolicy

    fam = get_family("point-robot")
    task = fam.train_tasks()[0]
    pol = MixturePolicy(ExpertPolicy(fam.expert_action), RandomPolicy(2), 0.25)
    obs = np.zeros((4000, 2))
    a = pol(obs, task, np.random.default_rng(0))
    is_expert = np.all(np.isclose(a, fam.expert_action(obs, task.params)), axis=1)
    assert abs((~is_expert).mean() - 0.25) < 0.03
    with pytest.raises(ValueError, match="probability"):
        MixturePolicy(pol, pol, 1.5)


def test_parallel_collection_gives_the_same_datasets(tmp_path):
    import dataclasses

    from metadiffuser import pipeline
    from metadiffuser.data.storage import load_datasets
    from metadiffuser.presets import make_config
    from metadiffuser.runs import RunDir, family_of

    cfg = make_config("point-robot", "quick")
    runs = {}
    for w in (1, 2):
        run = RunDir(tmp_path / f"w{w}")
        pipeline.collect(dataclasses.replace(cfg, workers=w), run, progress=False, log=lambda *a: None)
        runs[w] = run
    family = family_of(cfg)
    for q in ("expert", "random"):
        a = load_datasets(runs[1].data, family, family.train_tasks(), q)
        b = load_datasets(runs[2].data, family, family.train_tasks(), q)
        for da, db in zip(a, b):
            for ea, eb in zip(da.episodes, db.episodes):
                assert np.array_equal(ea.observations, eb.observations) and np.array_equal(ea.actions, eb.actions)
