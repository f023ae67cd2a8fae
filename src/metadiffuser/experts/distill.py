"""One conditioned expert from per-task ones: policy distillation with DAgger.

The paper's Oracle is one SAC expert per task. Here those are fine-tunes of the conditioned expert
(`metadiffuser expert train-tasks`), each far better on its task than the conditioned policy (Hopper:
~2x). Forty actors per family would change how a family ships and looks up its expert; a student
conditioned on the task's features that acts as each task's teacher keeps the one-file format and
the family's interface (`expert_action(obs, params)`). The student learns on the states it visits
itself (DAgger, Ross et al. 2011): round 0 rolls out the teachers, each later round the student,
every state labelled with its task's teacher's action; the student trains on all of them.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from metadiffuser.data.collect import rollout
from metadiffuser.data.policies import ExpertPolicy, Policy, RandomPolicy
from metadiffuser.envs.mujoco_base import MujocoFamily
from metadiffuser.envs.shipped_experts import SquashedGaussianActor, load_actor, save_actor, shipped_path
from metadiffuser.experts.config import DISTILL_DEFAULTS, read_expert_config
from metadiffuser.experts.export import best_record, read_progress
from metadiffuser.experts.sac import expert_policy, mujoco_family, own_task, snapshot_path
from metadiffuser.experts.training_log import training_provenance
from metadiffuser.provenance import code_revision, library_versions
from metadiffuser.runtime import Log


@dataclass(frozen=True)
class DistillConfig:
    rounds: int = 4  # DAgger rounds after the teachers' own rollouts
    episodes: int = 4  # rollouts per task and round
    noise_std: float = 0.1  # action noise of every rollout (the data collection's), so states spread
    steps: int = 2000  # gradient steps per round, on everything gathered so far
    batch_size: int = 256
    lr: float = 1e-3
    eval_episodes: int = 3
    seed: int = 0
    # The medium policy shipped beside the student, scored on the student's tasks and seeds: "start",
    # the conditioned expert the student starts from (Hopper-Param 204 against the student's 406,
    # half-way from random); "half", the conditioned run's snapshot whose training-time return is
    # nearest half-way from random to the student's (for a start close to its student: Walker-Param's
    # per-task runs gained 4% over theirs); "shipped", a copy of the package's medium policy.
    medium: str = "start"

    def __post_init__(self) -> None:
        if self.medium not in MEDIUMS:
            raise ValueError(f"unknown medium {self.medium!r}; choose from {MEDIUMS}")


MEDIUMS = ("start", "half", "shipped")


def default_distill_config(env: str) -> DistillConfig:
    """`expert distill`'s settings for `env` (DISTILL_DEFAULTS over DistillConfig's)."""
    return DistillConfig(**DISTILL_DEFAULTS.get(env, {}))


def _task_dirs(run: Path) -> dict[int, Path]:
    """The per-task runs under `run` (task_KK with progress), by task index."""
    out = {}
    for d in sorted(Path(run).glob("task_*")):
        if (d / "progress.jsonl").exists():
            cfg = read_expert_config(d)
            if cfg.task < 0:
                raise ValueError(f"{d} is not a per-task run (its config has task = -1)")
            out[cfg.task] = d
    if not out:
        raise FileNotFoundError(f"no per-task runs (task_KK/progress.jsonl) under {run}; train them with `metadiffuser expert train-tasks`")
    return out


def _state_step(run: Path) -> int:
    """The env steps of the learner state in `run` that the per-task runs start from (a run can be
    stopped before its configured steps)."""
    return int(json.loads((Path(run) / "train_state.json").read_text())["num_timesteps"])


def best_snapshot(run: Path, env: str) -> SquashedGaussianActor:
    best = best_record(read_progress(run))
    return load_actor(snapshot_path(run, best["step"]), env)[0]


def best_teachers(run: Path) -> dict[int, SquashedGaussianActor]:
    """Each per-task run's (`run`/task_KK) best evaluated snapshot, by task index."""
    return {k: best_snapshot(d, read_expert_config(d).env) for k, d in _task_dirs(run).items()}


def _inputs(family: MujocoFamily, obs: np.ndarray, params: np.ndarray) -> np.ndarray:
    feats = np.broadcast_to(family.expert_features(params), (len(obs), family.feature_dim))
    return np.concatenate([obs, feats], -1).astype(np.float32)


def task_returns(family: MujocoFamily, actor: SquashedGaussianActor | Policy, tasks: list[int], episodes: int, seed: int) -> dict[int, float]:
    """The mean return of an actor (or any policy) on each of `tasks` (Task.index), seeds seed + k."""
    policy = expert_policy(family, actor) if isinstance(actor, SquashedGaussianActor) else actor
    return {k: float(np.mean([ep.episode_return for ep in rollout(family, own_task(family, k), policy, episodes, seed + k)])) for k in tasks}


def distill(family: MujocoFamily, teachers: dict[int, SquashedGaussianActor], student: SquashedGaussianActor, cfg: DistillConfig, log: Log = print) -> list[dict]:
    """Train `student` in place to act as teachers[k] on task k; returns one record per round (the
    student's deterministic return on each task, the loss, the data size)."""
    gen = torch.Generator().manual_seed(cfg.seed)
    opt = torch.optim.Adam(student.parameters(), lr=cfg.lr)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    history = []
    for rnd in range(cfg.rounds + 1):
        for k, teacher in teachers.items():
            actor = teacher if rnd == 0 else student
            behaviour = ExpertPolicy(expert_policy(family, actor).expert_fn, cfg.noise_std)
            task = own_task(family, k)
            for ep in rollout(family, task, behaviour, cfg.episodes, cfg.seed + 1000 * rnd + 10 * k):
                x = _inputs(family, ep.observations[:-1], task.params)
                xs.append(x)
                ys.append(teacher.act(x).astype(np.float32))
        X, Y = torch.from_numpy(np.concatenate(xs)), torch.from_numpy(np.concatenate(ys))
        student.train()
        for _ in range(cfg.steps):
            i = torch.randint(0, len(X), (cfg.batch_size,), generator=gen)
            loss = (student(X[i]) - Y[i]).pow(2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        last = float(loss.detach())
        student.eval()
        returns = task_returns(family, student, list(teachers), cfg.eval_episodes, 777)
        history.append({"round": rnd, "transitions": len(X), "loss": last, "mean_return": float(np.mean(list(returns.values()))), "returns": returns})
        log(f"[distill] round {rnd}: {len(X)} labelled states, loss {last:.5f}, student mean return {history[-1]['mean_return']:.1f}")
    return history


def _mean(returns: dict[int, float]) -> float:
    return float(np.mean(list(returns.values())))


def _medium_record(records: list[dict], how: str, random_return: float, student_return: float) -> dict:
    """The conditioned run's snapshot shipped as the medium policy (DistillConfig.medium): its best
    ("start", the student's start), or the one nearest half-way from random to the student ("half")."""
    if how == "start":
        return best_record(records)
    goal = random_return + 0.5 * (student_return - random_return)
    return min(records, key=lambda r: (abs(r["eval_return"] - goal), r["step"]))


def _medium_meta(start_run: Path, records: list[dict], rec: dict, medium_return: float, expert_meta: dict, how: str) -> dict:
    """The JSON of a medium policy taken from the conditioned run (its snapshot `rec` of `records`),
    scored (`medium_return`) on the student's tasks and seeds."""
    which = "its best snapshot, the student's start" if how == "start" else "the snapshot nearest half-way from random to the student"
    return {
        "family": expert_meta["family"],
        "role": "medium",
        "step": rec["step"],
        "eval_return": medium_return,
        "random_return": expert_meta["random_return"],
        "expert_config": expert_meta["start_config"],
        "note": f"the conditioned expert the distilled student started from ({which}), scored on the teachers' tasks and seeds",
        **training_provenance(start_run, [r for r in records if r["step"] <= rec["step"]]),
        "libraries": expert_meta["libraries"],
    }


def distill_run(run: Path, dest: Path, cfg: DistillConfig, log: Log = print) -> Path:
    """Distil the per-task experts under `run` into one conditioned actor, written as `dest`/<env>/
    expert.safetensors (+ JSON: the teachers, the rounds' returns, the whole recipe's settings), with a
    medium policy beside it (cfg.medium), so that `--data.experts-dir dest` collects with it (and
    `dest` = the package's weights folder ships it). The student starts from the best snapshot of
    the conditioned run the teachers were fine-tuned from (fresh without one)."""
    dirs = _task_dirs(run)
    teachers = best_teachers(run)
    tcfg = read_expert_config(next(iter(dirs.values())))
    family = mujoco_family(tcfg.env)
    tasks = sorted(teachers)
    some = teachers[tasks[0]]
    start_run = Path(tcfg.init_from) if tcfg.init_from else None
    if start_run is not None:
        student = best_snapshot(start_run, tcfg.env)
    elif cfg.medium != "shipped":
        raise ValueError(f"the per-task runs under {run} start from no conditioned run (init_from is empty): distill with --medium shipped")
    else:
        student = SquashedGaussianActor(some.in_dim, some.act_dim, some.hidden)
    out = Path(dest) / tcfg.env
    if cfg.medium == "shipped" and shipped_path(tcfg.env, "medium").resolve() == (out / "medium.safetensors").resolve():
        raise ValueError(f"--medium shipped would copy {out / 'medium.safetensors'} onto itself: distill with --medium start to ship")
    torch.manual_seed(cfg.seed)
    t0 = time.time()
    teacher_returns = {k: task_returns(family, a, [k], cfg.eval_episodes, 777)[k] for k, a in teachers.items()}
    random_return = _mean(task_returns(family, RandomPolicy(family.act_dim), tasks, cfg.eval_episodes, 777))
    start_actor = copy.deepcopy(student).eval()
    history = distill(family, teachers, student, cfg, log)
    # env steps of the whole recipe: the conditioned run's, then every per-task run's
    start_records = read_progress(start_run) if start_run is not None else []
    progress = {k: read_progress(d) for k, d in dirs.items()}
    steps = sum(records[-1]["step"] for records in [start_records, *progress.values()] if records)
    meta = {
        "family": tcfg.env,
        "role": "expert",
        "step": steps,
        "eval_return": history[-1]["mean_return"],
        "random_return": random_return,
        "distilled_from": str(run),
        "teacher_tasks": tasks,
        "teacher_returns": teacher_returns,
        "teacher_config": tcfg.to_json(),
        "start_config": read_expert_config(start_run).to_json() if start_run is not None else None,
        "start_step": _state_step(start_run) if start_run is not None else None,
        "distill_config": dataclasses.asdict(cfg),
        "rounds": history,
        "distill_seconds": time.time() - t0,
        "teacher_training": {k: training_provenance(d, progress[k]) for k, d in dirs.items()},
        "exported_by": code_revision(),
        "libraries": library_versions(),
    }
    out.mkdir(parents=True, exist_ok=True)
    if cfg.medium != "shipped" and start_run is not None:
        rec = _medium_record(start_records, cfg.medium, random_return, meta["eval_return"])
        medium = start_actor if cfg.medium == "start" else load_actor(snapshot_path(start_run, rec["step"]), tcfg.env)[0]
        medium_return = _mean(task_returns(family, medium, tasks, cfg.eval_episodes, 777))
        save_actor(out / "medium.safetensors", medium, _medium_meta(start_run, start_records, rec, medium_return, meta, cfg.medium))
    else:
        for suffix in (".safetensors", ".json"):
            shutil.copyfile(shipped_path(tcfg.env, "medium").with_suffix(suffix), out / f"medium{suffix}")
    save_actor(out / "expert.safetensors", student.eval(), json.loads(json.dumps(meta)))
    log(f"[distill] {tcfg.env}: student {history[-1]['mean_return']:.1f} against its teachers' {_mean(teacher_returns):.1f} on tasks {tasks} -> {out}")
    return out
