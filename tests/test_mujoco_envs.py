"""The MuJoCo task families against the benchmark definitions (../shared/reference/benchmarks.md)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from metadiffuser.envs import MUJOCO_FAMILIES as MUJOCO  # noqa: E402
from metadiffuser.envs import get_family  # noqa: E402
from metadiffuser.envs.base import Task  # noqa: E402

PARAM = ("hopper-param", "walker-param", "hopper-param-pearl", "walker-param-pearl")


def _random_rollout(family, task, steps: int, seed: int):
    """Yields (x_before, x_after, action, reward, terminated, env) along a random-action episode."""
    env = family.make_env(task)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    data = env.unwrapped.data
    for _ in range(steps):
        a = rng.uniform(-1.2, 1.2, family.act_dim)  # beyond the box: the env must clip
        before = data.body("torso").xpos.copy() if family.name.startswith("ant-dir") else data.qpos[:1].copy()
        obs, r, term, trunc, _ = env.step(a)
        after = data.body("torso").xpos.copy() if family.name.startswith("ant-dir") else data.qpos[:1].copy()
        yield before, after, np.clip(a, -1, 1), r, term, trunc, obs, env
        if term or trunc:
            return


@pytest.mark.parametrize("name", MUJOCO)
def test_reward_matches_formula(name):
    family = get_family(name)
    n = 0
    for task in family.test_tasks()[:2]:
        for before, after, a, r, _term, _trunc, obs, env in _random_rollout(family, task, 60, seed=task.index):
            dt = env.unwrapped.model.opt.timestep * env.unwrapped.frame_skip
            v = (after - before) / dt
            p = task.params
            if name == "cheetah-vel":
                expected = -abs(v[0] - p[0]) - 0.05 * np.sum(a**2)
            elif name == "cheetah-dir":
                expected = p[0] * v[0] - 0.05 * np.sum(a**2)
            elif name == "ant-dir":  # CORRO: progress along the direction, nothing else
                expected = v[0] * np.cos(p[0]) + v[1] * np.sin(p[0])
            elif name == "ant-dir-pearl":
                expected = v[0] * np.cos(p[0]) + v[1] * np.sin(p[0]) - 0.5 * np.sum(a**2) + 1.0
            elif name == "hopper-param":  # CORRO: no alive bonus
                expected = v[0] - 1e-3 * np.sum(a**2)
            else:
                expected = v[0] + 1.0 - 1e-3 * np.sum(a**2)
            assert r == pytest.approx(expected, rel=1e-6, abs=1e-6)
            assert obs.shape == (family.obs_dim,) and obs.dtype == np.float32
            n += 1
    assert n > 10


@pytest.mark.parametrize("name", MUJOCO)
def test_termination_matches_definition(name):
    family = get_family(name)
    ends = 0
    for seed in range(6):
        task = family.train_tasks()[seed % len(family.train_tasks())]
        for _, _, _, _, term, trunc, _, env in _random_rollout(family, task, 200, seed):
            qpos, qvel = env.unwrapped.data.qpos, env.unwrapped.data.qvel
            if name.startswith("cheetah") or name in ("ant-dir", "hopper-param"):  # CORRO's never end early
                healthy = True
            elif name == "walker-param":
                healthy = qpos[1] > 0.5
            elif name == "ant-dir-pearl":
                state = np.concatenate([qpos, qvel])
                healthy = np.isfinite(state).all() and 0.2 <= qpos[2] <= 1.0
            elif name == "hopper-param-pearl":
                state = np.concatenate([qpos, qvel])
                healthy = np.isfinite(state).all() and np.all(np.abs(state[2:]) < 100) and qpos[1] > 0.7 and abs(qpos[2]) < 0.2
            else:
                healthy = 0.8 < qpos[1] < 2.0 and -1.0 < qpos[2] < 1.0
            assert term == (not healthy)
            ends += term or trunc
    assert ends == 6


DT = {"hopper-param": 0.016, "walker-param": 0.016, "hopper-param-pearl": 0.016, "walker-param-pearl": 0.016}
OBS = {"cheetah-vel": 20, "cheetah-dir": 20, "ant-dir": 27, "ant-dir-pearl": 27, "hopper-param": 12, "walker-param": 18, "hopper-param-pearl": 11, "walker-param-pearl": 17}


def test_episode_length_dt_and_observation_size():
    for name in MUJOCO:
        family = get_family(name)
        env = family.make_env(family.test_tasks()[0])
        assert family.episode_length == 200
        assert env.unwrapped.dt == pytest.approx(DT.get(name, 0.05))
        obs, _ = env.reset(seed=0)
        assert family.obs_dim == OBS[name] and obs.shape == (OBS[name],)
    family = get_family("cheetah-vel")
    steps = list(_random_rollout(family, family.test_tasks()[0], 500, 0))
    assert len(steps) == 200 and steps[-1][5] and not any(s[4] for s in steps)


@pytest.mark.parametrize("name", ["ant-dir", "hopper-param"])
def test_corro_ant_and_hopper_run_200_steps_without_terminating(name):
    """Random actions topple both: CORRO's variants carry on, the PEARL ones end the episode."""
    for seed in range(2):
        for fam, full in ((get_family(name), True), (get_family(f"{name}-pearl"), False)):
            steps = list(_random_rollout(fam, fam.test_tasks()[seed], 300, seed))
            assert (len(steps) == 200 and steps[-1][5] and not any(s[4] for s in steps)) == full


@pytest.mark.parametrize("name", ["hopper-param", "walker-param"])
def test_corro_observation_is_qpos_and_qvel_unclipped(name):
    family = get_family(name)
    env = family.make_env(family.test_tasks()[0])
    env.reset(seed=1)
    data = env.unwrapped.data
    for _ in range(30):
        obs, *_ = env.step(np.ones(family.act_dim))
    np.testing.assert_allclose(obs, np.concatenate([data.qpos, data.qvel]), rtol=1e-6, atol=1e-5)
    assert obs[0] == pytest.approx(data.qpos[0], abs=1e-6)  # the absolute x is in it


def test_variants_are_recorded_apart():
    for name in ("ant-dir", "hopper-param", "walker-param"):
        corro, pearl = get_family(name).describe(), get_family(f"{name}-pearl").describe()
        assert corro["variant"] == "corro" and pearl["variant"] == "pearl" and corro != pearl
    assert "variant" not in get_family("cheetah-vel").describe()  # one definition: its data keep their settings


def test_cheetah_observation_is_the_original_20d():
    family = get_family("cheetah-vel")
    env = family.make_env(family.test_tasks()[0])
    obs, _ = env.reset(seed=3)
    data = env.unwrapped.data
    assert obs.shape == (20,)
    np.testing.assert_allclose(obs[:8], data.qpos[1:], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(obs[8:17], data.qvel, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(obs[17:], data.body("torso").xpos, rtol=1e-6, atol=1e-6)


def test_task_distributions_and_splits():
    vel = get_family("cheetah-vel")
    tasks = vel.all_tasks()
    goals = np.array([t.params[0] for t in tasks])
    assert len(tasks) == 40 and goals.min() >= 0 and goals.max() <= 3 and goals.std() > 0.5
    train, test = vel.train_tasks(), vel.test_tasks()
    assert len(train) == 30 and len(test) == 10 and not {t.index for t in train} & {t.index for t in test}
    assert get_family("cheetah-vel").test_tasks() == test  # same seed, same tasks
    other = type(vel)(task_seed=1)
    assert other.all_tasks() != tasks

    d = get_family("cheetah-dir")
    assert [t.params[0] for t in d.train_tasks()] == [1.0, -1.0] and d.train_tasks() == d.test_tasks()

    ant = get_family("ant-dir").all_tasks()
    theta = np.array([t.params[0] for t in ant])
    assert theta.min() >= 0 and theta.max() < 2 * np.pi and len(set(theta)) == 40

    for name, n in (("hopper-param", 41), ("walker-param", 32), ("hopper-param-pearl", 41), ("walker-param-pearl", 65)):
        fam = get_family(name)
        p = np.stack([t.params for t in fam.all_tasks()])
        assert p.shape == (40, n) and p.min() >= -3 and p.max() <= 3
        assert len(fam.train_tasks()) == 30 and len(fam.test_tasks()) == 10


FIELDS = ("body_mass", "body_inertia", "dof_damping", "geom_friction")
VARIED = {"walker-param": {"body_mass", "geom_friction"}}  # CORRO's Walker; every other -Param family varies all four


@pytest.mark.parametrize("name", PARAM)
def test_params_are_written_into_the_model(name):
    family = get_family(name)
    task = family.test_tasks()[0]
    env = family.make_env(task)
    base = {f: getattr(env.unwrapped.model, f).copy() for f in FIELDS}
    env.reset(seed=0)
    model = env.unwrapped.model
    mult = family.multipliers(task.params)
    assert set(mult) == VARIED.get(name, set(FIELDS))
    for f, b in base.items():
        np.testing.assert_allclose(getattr(model, f), b * mult[f] if f in mult else b)
    assert model.body_mass[0] == 0.0 and np.all(model.dof_damping[:3] == 0.0)  # zero entries stay zero
    lo, hi = 1.5**-3, 1.5**3
    nz = base["body_mass"] > 0
    ratio = model.body_mass[nz] / base["body_mass"][nz]
    assert np.all((ratio >= lo - 1e-12) & (ratio <= hi + 1e-12))
    if name.startswith("walker-param"):
        assert base["geom_friction"][model.geom("foot_geom").id, 0] == pytest.approx(0.9)
        assert base["geom_friction"][model.geom("foot_left_geom").id, 0] == pytest.approx(1.9)


def _trajectory(family, task, seed=0, steps=40):
    env = family.make_env(task)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    out = [obs]
    for _ in range(steps):
        obs, _, term, _, _ = env.step(rng.uniform(-1, 1, family.act_dim))
        out.append(obs)
        if term:
            break
    return np.stack(out)


@pytest.mark.parametrize("name", PARAM)
def test_which_fields_vary_across_tasks(name):
    family = get_family(name)
    values = {f: [] for f in FIELDS}
    for task in family.test_tasks()[:3]:
        env = family.make_env(task)
        env.reset(seed=0)
        for f in FIELDS:
            values[f].append(getattr(env.unwrapped.model, f).copy())
    varied = {f for f, vs in values.items() if any(not np.array_equal(vs[0], v) for v in vs[1:])}
    assert varied == VARIED.get(name, set(FIELDS))


@pytest.mark.parametrize("name", PARAM)
def test_params_change_the_dynamics(name):
    family = get_family(name)
    a, b = family.test_tasks()[:2]
    ta, ta2, tb = _trajectory(family, a), _trajectory(family, a), _trajectory(family, b)
    np.testing.assert_array_equal(ta, ta2)  # same task, same seed: bit-identical
    n = min(len(ta), len(tb))
    assert np.abs(ta[1:n] - tb[1:n]).max() > 1e-2
    # unrandomised: all exponents zero gives Gymnasium's physics at the original time step
    zero = Task(name, 0, np.zeros_like(a.params))
    env = family.make_env(zero)
    env.reset(seed=0)
    assert env.unwrapped.model.opt.timestep == pytest.approx(0.004)


def test_set_params_switches_task_in_place():
    family = get_family("hopper-param")
    a, b = family.test_tasks()[:2]
    env = family.make_env(a)
    env.reset(seed=0)
    env.set_params(b.params)
    env.reset(seed=0)
    np.testing.assert_allclose(env.unwrapped.model.body_mass[1:], family.make_env(b).unwrapped.model.body_mass[1:] * family.multipliers(b.params)["body_mass"][1:])


def test_expert_features_batch():
    for name in MUJOCO:
        family = get_family(name)
        p = np.stack([t.params for t in family.test_tasks()])
        f = family.expert_features(p)
        assert f.shape == (len(p), family.feature_dim) and np.abs(f).max() <= 1.0 + 1e-9
        np.testing.assert_allclose(f[0], family.expert_features(p[0]))
