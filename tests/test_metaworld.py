"""Meta-World ML1 families: tasks from ML1's fixed goals (deterministic, train and test disjoint),
the goal hidden in every stored observation, and the scripted expert succeeding on the test goals."""

import numpy as np
import pytest

pytest.importorskip("metaworld")

from metadiffuser.data.collect import collect_task  # noqa: E402
from metadiffuser.data.policies import ExpertPolicy, RandomPolicy  # noqa: E402
from metadiffuser.envs import get_family  # noqa: E402
from metadiffuser.envs.metaworld import GOAL_SLOT, _benchmark  # noqa: E402
from metadiffuser.evaluation.rollout import oracle_policy, run_episodes  # noqa: E402
from metadiffuser.presets import make_config  # noqa: E402

NAMES = ["metaworld-reach", "metaworld-push", "metaworld-pick-place"]


def test_tasks_are_mls_goals_deterministic_and_disjoint():
    f = get_family("metaworld-reach")
    train, test = f.train_tasks(), f.test_tasks()
    assert (len(train), len(test), f.obs_dim, f.act_dim, f.episode_length) == (50, 10, 39, 4, 500)
    assert {t.index for t in train}.isdisjoint({t.index for t in test})
    goals_train = np.stack([t.params[-3:] for t in train])
    goals_test = np.stack([t.params[-3:] for t in test])
    assert np.min(np.linalg.norm(goals_train[:, None] - goals_test[None], axis=-1)) > 1e-3
    assert len(np.unique(goals_train.round(6), axis=0)) == 50
    _benchmark.cache_clear()  # a fresh ML1 with the same seed gives the same tasks
    again = get_family("metaworld-reach")
    assert again.train_tasks() == train and again.test_tasks() == test
    cfg = make_config("metaworld-reach", "cpu")
    assert cfg.context.h == 10 and cfg.diffusion.horizon == 16 and cfg.data.episodes_per_task == 4


def test_more_train_goals_extend_mls_own_and_keep_the_test_goals():
    """data.train_tasks: ML1's 50 goals come first, the extra ones (further ML1 seeds) start the
    object elsewhere, the test goals are unchanged and the data identity records the count."""
    from dataclasses import replace

    from metadiffuser.runs import family_of

    base = get_family("metaworld-push")
    cfg = make_config("metaworld-push", "cpu")
    wide = family_of(replace(cfg, data=replace(cfg.data, train_tasks=120)))
    train, test = wide.train_tasks(), wide.test_tasks()
    assert len(train) == 120 and wide.n_tasks == 130
    assert [t.params.tolist() for t in train[:50]] == [t.params.tolist() for t in base.train_tasks()]
    assert [t.params.tolist() for t in test] == [t.params.tolist() for t in base.test_tasks()]
    assert [t.index for t in test] == list(range(120, 130))
    starts = np.stack([t.params[:3] for t in train])
    assert len(np.unique(starts.round(6), axis=0)) == 120  # every goal starts the puck somewhere new
    tests_starts = np.stack([t.params[:3] for t in test])
    assert np.min(np.linalg.norm(starts[:, None] - tests_starts[None], axis=-1)) > 1e-4
    env = wide.make_env(train[100])
    env.reset(seed=0)
    assert np.allclose(env.unwrapped._target_pos, train[100].params[-3:])
    assert wide.describe()["train_goals"] == 120 and "train_goals" not in base.describe()
    few = family_of(replace(cfg, data=replace(cfg.data, train_tasks=10)))
    assert [t.params.tolist() for t in few.train_tasks()] == [t.params.tolist() for t in base.train_tasks()[:10]]
    with pytest.raises(ValueError, match="Meta-World families"):
        family_of(replace(make_config("point-robot", "quick"), data=replace(cfg.data, train_tasks=5)))


def test_stored_observations_hide_the_goal_and_rewards_are_metaworlds():
    f = get_family("metaworld-push")
    task = f.test_tasks()[0]
    ds = collect_task(f, task, "expert", ExpertPolicy(f.expert_action), 1, seed=0)
    ep = ds.episodes[0]
    assert len(ep) == 500 and ep.truncations[-1] and not ep.terminations.any()
    assert np.all(ep.observations[:, GOAL_SLOT] == 0)
    assert np.all((ep.rewards >= 0) & (ep.rewards <= 10))
    rnd = collect_task(f, task, "random", RandomPolicy(f.act_dim), 1, seed=0).episodes[0]
    assert ep.episode_return > 2 * rnd.episode_return  # the expert saw the true goal


@pytest.mark.parametrize("name", NAMES)
def test_scripted_expert_succeeds_on_the_test_goals(name):
    f = get_family(name)
    test = f.test_tasks()
    success = np.zeros((len(test), 1), dtype=bool)
    returns = run_episodes(f, test, oracle_policy(f, test, 1), 1, seed=0, success=success)
    assert success.mean() >= 0.9, f"{name}: expert success {success.mean():.2f}"
    assert returns.mean() > 3000


def test_success_rates_are_summarised_beside_returns():
    from metadiffuser.evaluation.report import make_record, summarize, summary_columns

    oracle = np.full((2, 1), 10.0)
    recs = [
        make_record("metaworld-reach", "metadiffuser", "expert", s, np.full((2, 1), 8.0), oracle, success_rate=sr, oracle_success_rate=1.0)
        for s, sr in ((0, 0.5), (1, 1.0))
    ]
    (row,) = summarize(recs)
    assert row["success_rate"] == 0.75 and row["oracle_success_rate"] == 1.0
    assert summary_columns([row])[-2:] == ["success_rate", "oracle_success_rate"]
    without = [{k: v for k, v in r.items() if "success" not in k} for r in recs]  # families with no success signal
    assert "success_rate" not in summary_columns(summarize(without))


def test_experiment_tables_show_success_rates(tmp_path):
    from metadiffuser.experiments.definitions import get_experiment
    from metadiffuser.experiments.runner import write_tables

    row = {"column": "MetaDiffuser expert", "seeds": 1, "mean_return": 4000.0, "seed_std": 0.0, "oracle_return": 4800.0,
           "fraction_of_oracle": 0.83, "paper_return": 4708.7, "paper_fraction": float("nan"), "success_rate": 0.9, "oracle_success_rate": 1.0}
    write_tables(get_experiment("warm-start"), make_config("point-robot", "quick"), tmp_path, [row])
    text = (tmp_path / "warm-start.md").read_text()
    assert "| success_rate | oracle_success_rate |" in text and "| 0.900 | 1.000 |" in text
    assert "orderings" not in text  # no claim of Table 2 has both its columns here
    assert "Left out" not in text
    from metadiffuser.experiments.definitions import select_arms

    write_tables(select_arms(get_experiment("warm-start"), ("MetaDiffuser", "Prompt-DT")), make_config("point-robot", "quick"), tmp_path, [row])
    assert "Left out of this run (`--arms`): CORRO expert, CORRO medium, CORRO random." in (tmp_path / "warm-start.md").read_text()


def test_the_medium_calibration_is_part_of_the_data_identity():
    """A change in how many goals calibrate the medium mixture changes the data, so the family's
    description (stored with the datasets) records it; families that calibrate on all tasks don't."""
    assert get_family("metaworld-reach").describe()["calibration_tasks"] == 5
    assert "calibration_tasks" not in get_family("point-robot").describe()


def test_reach_hides_its_resting_object_from_the_encoder_in_every_preset():
    """Meta-World reach's object position (obs[4:7], obs[22:25]) is drawn with the goal but read by
    neither reward nor dynamics: every preset hides it from E. Push and pick-place move the object,
    so they keep it."""
    for preset in ("quick", "cpu", "paper"):
        assert make_config("metaworld-reach", preset).context.hidden_obs == (4, 5, 6, 22, 23, 24)
        assert make_config("metaworld-push", preset).context.hidden_obs == ()
        assert make_config("metaworld-pick-place", preset).context.hidden_obs == ()
    family = get_family("metaworld-reach")
    hidden = list(family.task_irrelevant_obs)
    for task in family.train_tasks()[:3]:  # the dims hold the object ML1 drew for the task (rand_vec[:3])
        obs, _ = family.make_env(task).reset(seed=0)
        np.testing.assert_allclose(obs[hidden], np.tile(task.params[:3], 2), atol=1e-5)
