"""Roll behaviour policies out in a task's env to build its offline datasets."""

from __future__ import annotations

import numpy as np

from metadiffuser.data.episodes import Episode, TaskDataset
from metadiffuser.data.policies import ExpertPolicy, MixturePolicy, Policy, RandomPolicy
from metadiffuser.envs.base import Task, TaskFamily


def rollout(family: TaskFamily, task: Task, policy: Policy, n_episodes: int, seed: int) -> list[Episode]:
    """`n_episodes` episodes of `policy` on `task`, stepped together (one policy call per step).

    Env `i` is reset with seed `seed + i` and the policy draws from `default_rng(seed)`, so the
    result is a pure function of its arguments.
    """
    rng = np.random.default_rng(seed)
    envs = [family.make_env(task) for _ in range(n_episodes)]
    obs = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]).astype(np.float64)
    buf_obs = [[o.copy()] for o in obs]  # copies: obs is updated in place below
    buf_act: list[list[np.ndarray]] = [[] for _ in envs]
    buf_rew: list[list[float]] = [[] for _ in envs]
    buf_term: list[list[bool]] = [[] for _ in envs]
    buf_trunc: list[list[bool]] = [[] for _ in envs]
    active = list(range(n_episodes))
    while active:
        actions = policy(obs[active], task, rng)
        still = []
        for j, i in enumerate(active):
            o, r, term, trunc, _ = envs[i].step(actions[j])
            obs[i] = o
            buf_obs[i].append(np.asarray(o, dtype=np.float64))
            buf_act[i].append(np.asarray(actions[j], dtype=np.float64))
            buf_rew[i].append(float(r))
            buf_term[i].append(bool(term))
            buf_trunc[i].append(bool(trunc))
            if not (term or trunc):
                still.append(i)
        active = still
    for env in envs:
        env.close()
    return [
        Episode(
            observations=np.asarray(buf_obs[i], dtype=np.float32),
            actions=np.asarray(buf_act[i], dtype=np.float32),
            rewards=np.asarray(buf_rew[i], dtype=np.float32),
            terminations=np.asarray(buf_term[i], dtype=bool),
            truncations=np.asarray(buf_trunc[i], dtype=bool),
        )
        for i in range(n_episodes)
    ]


def mean_return(family: TaskFamily, tasks: list[Task], policy: Policy, n_episodes: int, seed: int) -> float:
    return float(
        np.mean([ep.episode_return for k, t in enumerate(tasks) for ep in rollout(family, t, policy, n_episodes, seed + 1000 * k)])
    )


def calibrate_medium(
    family: TaskFamily, tasks: list[Task], expert: Policy, random: Policy, seed: int, target: float = 0.5, iters: int = 10
) -> tuple[float, dict]:
    """The random-action probability p of the expert/random mixture whose return sits at
    `target` of the way from the random to the expert return, found by bisection on the
    training tasks (return falls monotonically with p)."""
    r_exp = mean_return(family, tasks, expert, 4, seed)
    r_rand = mean_return(family, tasks, random, 4, seed)
    goal = r_rand + target * (r_exp - r_rand)
    lo, hi = 0.0, 1.0
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        r_mid = mean_return(family, tasks, MixturePolicy(expert, random, mid), 4, seed)
        lo, hi = (mid, hi) if r_mid > goal else (lo, mid)
    p = 0.5 * (lo + hi)
    return p, {"expert_return": r_exp, "random_return": r_rand, "target_return": goal, "p_random": p}


def behaviour_policies(family: TaskFamily, expert_noise: float, medium_p: float, expert_random_prob: float = 0.0) -> dict[str, Policy]:
    """The three data qualities of an analytic-expert family.

    The expert's data may explore, by Gaussian action noise (where it enters: the family's
    `noisy_expert_action`, before the clip for Point-Robot's saturating controller) or by an
    occasional uniform action (the other steps stay exactly expert); both spread the data over
    states off the expert's path.
    """
    random = RandomPolicy(family.act_dim)
    expert: Policy = ExpertPolicy(family.expert_action, noise_std=expert_noise, noisy_fn=family.noisy_expert_action)
    if expert_random_prob > 0:
        expert = MixturePolicy(expert, random, expert_random_prob)
    return {"expert": expert, "medium": MixturePolicy(ExpertPolicy(family.expert_action), random, medium_p), "random": random}


def make_behaviour_policies(family: TaskFamily, train: list[Task], data_cfg, seed: int) -> tuple[dict[str, Policy], dict]:
    """The expert / medium / random policies of a family, and how the medium one was obtained.

    Families with learned experts (the MuJoCo ones) ship a SAC expert and an earlier snapshot
    of it as the medium policy; analytic-expert families (Point-Robot) get a medium policy by
    mixing the expert with uniform actions, calibrated to sit half-way in return.
    """
    if family.learned_experts:
        random = RandomPolicy(family.act_dim)
        expert: Policy = ExpertPolicy(family.expert_action, noise_std=data_cfg.expert_noise, noisy_fn=family.noisy_expert_action)
        if data_cfg.expert_random_prob > 0:
            expert = MixturePolicy(expert, random, data_cfg.expert_random_prob)
        policies = {"expert": expert, "medium": ExpertPolicy(family.medium_action), "random": random}
        return policies, {"medium_source": "shipped SAC snapshot", "experts": family.expert_info()}
    expert, rnd = ExpertPolicy(family.expert_action), RandomPolicy(family.act_dim)
    n_calib = family.calibration_tasks or len(train)  # 500-step families calibrate on a few tasks
    p_medium, calib = calibrate_medium(family, train[:n_calib], expert, rnd, seed=seed, target=data_cfg.medium_target)
    return behaviour_policies(family, data_cfg.expert_noise, p_medium, data_cfg.expert_random_prob), calib


def collect_task(family: TaskFamily, task: Task, quality: str, policy: Policy, n_episodes: int, seed: int) -> TaskDataset:
    """`n_episodes` episodes of at least two steps (a policy that falls at once is re-rolled
    with the next seeds; a one-step episode is not valid data, see Episode.validate)."""
    episodes = [e for e in rollout(family, task, policy, n_episodes, seed) if len(e) >= 2]
    for attempt in range(1, 20):
        if len(episodes) >= n_episodes:
            break
        more = rollout(family, task, policy, n_episodes, seed + 7919 * attempt)
        episodes += [e for e in more if len(e) >= 2]
    ds = TaskDataset(task, quality, episodes[:n_episodes])
    ds.validate(family.obs_dim, family.act_dim)
    return ds
