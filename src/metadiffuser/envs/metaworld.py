"""Meta-World ML1 families (paper appendix, Table "MetaWorld"): reach, push and pick-place.

Needs the optional `metaworld` extra (Meta-World 3.1.1 pins mujoco 3.3.0):
`pip install -e ".[metaworld]"`.

Tasks are ML1's own goals for a fixed benchmark seed: its 50 train goals are the training
tasks and the first `n_test` of its 50 test goals (ML1 draws them with seed + 1, so they are
disjoint from the train goals) are the test tasks. Observations are ML1's: 39-D with the goal
slot obs[36:39] zeroed, so the goal is hidden and must be inferred from rewards. Episodes
last 500 steps (Meta-World truncates there); reward in [0, 10] per step, and each episode's
success (the env's `info["success"]` at any step) is reported beside its return.

`data.train_tasks` widens the training set beyond ML1's 50 goals. Each ML1 goal also fixes the
object's start, so a planner trained on 50 goals has seen 50 starts; the extra goals are the train
goals of ML1 benchmarks built with seeds `benchmark_seed + 1000 + k` (k = 0, 1, ...), which never
meets ML1's test seed (`benchmark_seed + 1`), so train and test stay disjoint.

A task's parameters are ML1's `rand_vec` (initial object position and goal, 6-D) followed by
the env's resulting target position (3-D), which is what the scripted experts read: the
expert sees the observation with the true target written into the goal slot, the stored data
keeps it hidden.
"""

from __future__ import annotations

import pickle
from functools import lru_cache

import gymnasium as gym
import numpy as np

from metadiffuser.envs.base import Task, TaskFamily

GOAL_SLOT = slice(36, 39)
# The object's position in the current and the previous frame (obs[4:7], obs[22:25]). ML1 draws it
# with the goal, but reach's reward and dynamics never read it: on reach it is a task label that
# means nothing (docs/results/metaworld.md). On push and pick-place it is the thing the task moves.
OBJECT_POS = (4, 5, 6, 22, 23, 24)
ML1_GOALS = 50  # goals per ML1 benchmark and split
EXTRA_SEED_OFFSET = 1000  # extra train goals come from ML1 benchmarks seeded benchmark_seed + 1000 + k
ML1_NAMES = {"metaworld-reach": "reach-v3", "metaworld-push": "push-v3", "metaworld-pick-place": "pick-place-v3"}


def _require_metaworld():
    try:
        import metaworld
    except ImportError as e:
        raise ImportError(
            "the Meta-World families need the optional extra: pip install -e \".[metaworld]\" (Meta-World 3.1.1, mujoco 3.3.0)"
        ) from e
    return metaworld


def _task_params(env, tasks) -> np.ndarray:
    """[len(tasks), 9]: each ML1 task record's rand_vec and the resulting target of `env`."""
    rows = []
    for t in tasks:
        env.set_task(t)
        env.reset(seed=0)
        rows.append(np.concatenate([pickle.loads(t.data)["rand_vec"], env._target_pos]))  # ML1's own task records
    return np.asarray(rows, dtype=np.float64)


@lru_cache(maxsize=8)
def _benchmark(ml1_name: str, seed: int, n_train: int = ML1_GOALS):
    """(ML1 benchmark, train task records, train params [n_train, 9], test params [50, 9]);
    building ML1 takes seconds, so one per (task name, seed, n_train) is kept for the process."""
    make = _require_metaworld().ML1
    ml1 = make(ml1_name, seed=seed)
    records = list(ml1.train_tasks)
    k = 0
    while len(records) < n_train:
        records += make(ml1_name, seed=seed + EXTRA_SEED_OFFSET + k).train_tasks
        k += 1
    records = records[:n_train]
    env = ml1.train_classes[ml1_name]()
    out = ml1, records, _task_params(env, records), _task_params(env, ml1.test_tasks)
    env.close()
    return out


class MetaWorldTaskEnv(gym.Wrapper):
    """One ML1 task; successes are kept in `info["success"]` as Meta-World reports them."""

    def __init__(self, env: gym.Env, task: Task):
        super().__init__(env)
        self.task = task

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return np.asarray(obs, dtype=np.float32), info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0))
        return np.asarray(obs, dtype=np.float32), float(r), bool(term), bool(trunc), info


class MetaWorldFamily(TaskFamily):
    obs_dim = 39
    act_dim = 4
    episode_length = 500
    n_test = 10
    reports_success = True
    suite = "metaworld"
    calibration_tasks = 5  # the medium mixture is calibrated on this many train goals (500-step episodes)

    def __init__(self, name: str, benchmark_seed: int = 0, n_test: int = 10):
        if name not in ML1_NAMES:
            raise ValueError(f"unknown Meta-World family {name!r}; known: {', '.join(ML1_NAMES)}")
        self.name, self.ml1_name, self.task_seed, self.n_test = name, ML1_NAMES[name], benchmark_seed, n_test
        self.task_irrelevant_obs = OBJECT_POS if name == "metaworld-reach" else ()
        self.n_train = ML1_GOALS
        self._policy = None

    def use_train_tasks(self, n: int) -> None:
        """Train on `n` goals: ML1's first `n`, or its 50 and goals from further ML1 seeds."""
        if n < 1:
            raise ValueError(f"data.train_tasks must be >= 1 (0: ML1's {ML1_GOALS}), got {n}")
        self.n_train = n

    @property
    def _data(self):
        return _benchmark(self.ml1_name, self.task_seed, self.n_train)

    @property
    def n_tasks(self) -> int:  # type: ignore[override]
        return self.n_train + self.n_test

    def _sample_params(self, n: int, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError("Meta-World tasks are ML1's fixed goals: use train_tasks() / test_tasks()")

    def _split(self) -> tuple[list[Task], list[Task]]:
        _, _, train, test = self._data
        train_tasks = [Task(self.name, i, p) for i, p in enumerate(train)]
        test_tasks = [Task(self.name, len(train) + j, p) for j, p in enumerate(test[: self.n_test])]
        return train_tasks, test_tasks

    def all_tasks(self) -> list[Task]:
        train, test = self._split()
        return train + test

    def sample_tasks(self, n: int, seed: int) -> list[Task]:
        raise NotImplementedError("Meta-World tasks are ML1's fixed goals: use train_tasks() / test_tasks()")

    def _ml1_task(self, task: Task):
        ml1, records, _, _ = self._data
        if task.index < len(records):
            return records[task.index]
        return ml1.test_tasks[task.index - len(records)]

    def make_env(self, task: Task) -> gym.Env:
        ml1 = self._data[0]
        env = ml1.train_classes[self.ml1_name]()  # test goals use the same env class
        env.set_task(self._ml1_task(task))
        return MetaWorldTaskEnv(env, task)

    def expert_action(self, obs: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Meta-World's scripted policy, shown the true target in the goal slot."""
        obs = np.array(obs, dtype=np.float64, copy=True)
        flat = obs.reshape(-1, self.obs_dim)
        targets = np.broadcast_to(np.asarray(params, dtype=np.float64).reshape(-1, params.shape[-1])[..., -3:], (len(flat), 3))
        flat[:, GOAL_SLOT] = targets
        policy = self._scripted()
        return np.stack([np.clip(policy.get_action(o), -1.0, 1.0) for o in flat]).reshape(*obs.shape[:-1], self.act_dim)

    def _scripted(self):
        if self._policy is None:
            _require_metaworld()
            from metaworld import policies

            cls = {"reach-v3": policies.SawyerReachV3Policy, "push-v3": policies.SawyerPushV3Policy, "pick-place-v3": policies.SawyerPickPlaceV3Policy}
            self._policy = cls[self.ml1_name]()
        return self._policy

    def context_features(self, params: np.ndarray) -> np.ndarray:
        """Object start, goal and target (metres, roughly unit scale) for Ours+GT."""
        return np.asarray(params, dtype=np.float64)

    def param_summary(self, params: np.ndarray) -> float:
        return float(np.asarray(params).reshape(-1)[-3])  # target x

    def describe(self) -> dict:
        out = {**super().describe(), "ml1": self.ml1_name, "benchmark_seed": self.task_seed}
        if self.n_train != ML1_GOALS:  # left out at ML1's own count, so data collected before stay valid
            out["train_goals"] = self.n_train
        return out
