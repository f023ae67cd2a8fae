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


def test_the_default_expert_data_differ_per_episode_at_little_cost():
    """Point-Robot's expert noise (presets.ANALYTIC_EXPERT) enters before the clip: saturated steps
    stay saturated, every episode of a task differs, and the data's mean return stays within 0.1 of
    the noiseless expert's."""
    import numpy as np

    from metadiffuser.data.collect import rollout
    from metadiffuser.data.policies import ExpertPolicy
    from metadiffuser.envs import get_family
    from metadiffuser.presets import ANALYTIC_EXPERT

    family = get_family("point-robot")
    sigma = ANALYTIC_EXPERT["data.expert_noise"]
    assert sigma > 0
    noisy = ExpertPolicy(family.expert_action, sigma, noisy_fn=family.noisy_expert_action)
    clean = ExpertPolicy(family.expert_action)
    far, goal = np.zeros((1, 2)), np.array([[0.7, 0.7]])  # 7 steps away in each axis: saturated
    noise = np.array([[-0.3, 0.2]])
    assert np.array_equal(family.noisy_expert_action(far, goal, noise, family.expert_action(far, goal)), [[1.0, 1.0]])
    gaps, distinct = [], []
    for task in family.train_tasks()[:6]:
        eps = rollout(family, task, noisy, 20, seed=7)
        ref = rollout(family, task, clean, 1, seed=7)[0]
        gaps.append(ref.episode_return - np.mean([e.episode_return for e in eps]))
        distinct.append(len({e.actions.round(6).tobytes() for e in eps}) / len(eps))
    assert min(distinct) >= 0.9, distinct
    assert 0 <= np.mean(gaps) < 0.1, gaps


def test_point_robots_cpu_and_paper_presets_collect_diverse_expert_data():
    """The default job's data come from the noisy analytic expert; the quick preset (tests) and the
    MuJoCo families (SAC experts, their own noise) do not take the layer."""
    from metadiffuser.presets import ANALYTIC_EXPERT, make_config

    sigma = ANALYTIC_EXPERT["data.expert_noise"]
    assert make_config("point-robot", "cpu").data.expert_noise == sigma
    assert make_config("point-robot", "paper").data.expert_noise == sigma
    assert make_config("point-robot", "quick").data.expert_noise == 0.0
    assert make_config("cheetah-vel", "paper").data.expert_noise != sigma
