"""Point-Robot: reward formula, dynamics, termination, task distribution and split."""

import numpy as np
import pytest

from metadiffuser.data.collect import rollout
from metadiffuser.data.policies import ExpertPolicy, RandomPolicy
from metadiffuser.envs import get_family


def test_reward_and_dynamics_follow_the_formula_on_random_rollouts():
    fam = get_family("point-robot")
    task = fam.test_tasks()[0]
    env = fam.make_env(task)
    obs, _ = env.reset(seed=0)
    assert np.array_equal(obs, [0.0, 0.0])
    rng = np.random.default_rng(0)
    for t in range(fam.episode_length):
        a = rng.uniform(-2, 2, size=2)  # out-of-box actions get clipped
        nxt, r, term, trunc, _ = env.step(a)
        want = obs + 0.1 * np.clip(a, -1, 1)
        assert np.allclose(nxt, want, atol=1e-6)
        assert r == pytest.approx(-np.linalg.norm(want - task.params), abs=1e-6)
        assert not term and trunc == (t == fam.episode_length - 1)
        obs = nxt


def test_tasks_split_and_seed():
    fam = get_family("point-robot")
    train, test = fam.train_tasks(), fam.test_tasks()
    assert len(train) == 30 and len(test) == 10
    assert not {t.index for t in train} & {t.index for t in test}
    assert [t.params.tolist() for t in fam.sample_tasks(5, 3)] == [t.params.tolist() for t in fam.sample_tasks(5, 3)]
    assert fam.sample_tasks(5, 3)[0] != fam.sample_tasks(5, 4)[0]
    goals = np.stack([t.params for t in train + test])
    assert np.allclose(np.linalg.norm(goals, axis=1), 1) and (goals[:, 1] >= 0).all()
    sq = get_family("point-robot-square").sample_tasks(200, 0)
    assert np.abs(np.stack([t.params for t in sq])).max() <= 1
    with pytest.raises(ValueError, match="unknown env"):
        get_family("point-robott")


def test_oracle_and_random_returns():
    fam = get_family("point-robot")
    tasks = fam.sample_tasks(200, 7)
    expert = np.mean([rollout(fam, t, ExpertPolicy(fam.expert_action), 1, 0)[0].episode_return for t in tasks])
    assert expert == pytest.approx(-3.84, abs=0.1)  # the optimal controller of this variant
    rnd = np.mean([rollout(fam, t, RandomPolicy(2), 2, 0)[0].episode_return for t in tasks[:50]])
    assert rnd < -15


def test_collected_episodes_obey_the_dynamics_from_the_first_step():
    fam = get_family("point-robot")
    task = fam.train_tasks()[3]
    for policy in (ExpertPolicy(fam.expert_action, noise_std=0.3), RandomPolicy(2)):
        for ep in rollout(fam, task, policy, 3, seed=5):
            assert np.array_equal(ep.observations[0], [0.0, 0.0])
            step = ep.observations[1:] - ep.observations[:-1]
            assert np.allclose(step, 0.1 * np.clip(ep.actions, -1, 1), atol=1e-6)
            assert np.allclose(ep.rewards, -np.linalg.norm(ep.observations[1:] - task.params, axis=1), atol=1e-5)
