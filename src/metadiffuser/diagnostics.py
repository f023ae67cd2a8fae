"""Helpers the diagnostics in bench/ share: each answers one question about a trained run (what its
contexts carry, what its planner does, how its return moves with training), and these are the
pieces more than one of them reads a run through.

The layer above the command line: a helper may call the CLI as a user would (`evaluate_snapshot`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from metadiffuser.cli import main as cli
from metadiffuser.data.episodes import TaskDataset
from metadiffuser.data.storage import load_datasets
from metadiffuser.data.windows import transitions
from metadiffuser.evaluation.rollout import infer_contexts


def param_slice(text: str) -> slice:
    """'-3:' -> slice(-3, None); '' -> every parameter."""
    if not text:
        return slice(None)
    a, _, b = text.partition(":")
    return slice(int(a) if a else None, int(b) if b else None)


def contexts(model, norms, cfg, family, data) -> np.ndarray:
    """[n, z_dim]: each dataset's z, as `evaluate` infers a test task's (the context model alone,
    so a run with a pretrained context and no generator yet can be read), with bench/context/goal_probe.py's
    generator seed."""
    g = torch.Generator().manual_seed(1000)
    return infer_contexts(model, data, norms, cfg.eval.context_windows, family.obs_dim, family.act_dim, g).numpy()


def overwrite(ds: TaskDataset, dims: list[slice], donor: TaskDataset) -> TaskDataset:
    """`ds` with observation dims `dims` set to the donor's first observation there, in every step."""
    ref = donor.episodes[0].observations[0]
    episodes = []
    for ep in ds.episodes:
        obs = ep.observations.copy()
        for d in dims:
            obs[:, d] = ref[d]
        episodes.append(dataclasses.replace(ep, observations=obs))
    return dataclasses.replace(ds, episodes=episodes)


def task_transitions(run, family, tasks, qualities) -> list[np.ndarray]:
    """Per training task, its raw (s, a, r, s') rows over the context model's training qualities."""
    per_quality = [load_datasets(run.data, family, tasks, q) for q in qualities]
    return [np.concatenate([transitions(ep) for dss in per_quality for ep in dss[i].episodes]) for i in range(len(tasks))]


def true_next(family, task, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """[N, 1 + obs_dim]: (r, s') of each (s, a) under `task`, stepped from the exact state s."""
    env = family.make_env(task)
    env.reset(seed=0)
    nq = env.unwrapped.model.nq
    if states.shape[1] != nq + env.unwrapped.model.nv:
        raise ValueError(f"{family.name}'s observation ({states.shape[1]}-D) is not its full simulator state (nq + nv = {nq + env.unwrapped.model.nv})")
    out = []
    for s, a in zip(states, actions):
        family.restore_state(env, (s[:nq], s[nq:]))
        s2, r, *_ = env.step(a)
        out.append(np.concatenate([[r], s2]))
    env.close()
    return np.asarray(out, np.float32)


def warm_start_pairs(run, family, agent, per_task: int) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
    """`per_task` (state, action) pairs drawn from each test task's expert warm-start data, and that
    task's z from the same data (as at meta-test time): observations [T * per_task, obs_dim], the
    data's actions there [T * per_task, act_dim] and contexts [T * per_task, z]."""
    warm = load_datasets(run.data, family, family.test_tasks(), "expert")
    z_task = agent.contexts(warm, torch.Generator().manual_seed(0))
    rng = np.random.default_rng(0)
    obs, act, zs = [], [], []
    for j, ds in enumerate(warm):
        states = np.concatenate([e.observations[:-1] for e in ds.episodes])
        pick = rng.integers(0, len(states), per_task)
        obs.append(states[pick])
        act.append(np.concatenate([e.actions for e in ds.episodes])[pick])
        zs.append(z_task[j : j + 1].expand(per_task, -1))
    return np.concatenate(obs).astype(np.float32), np.concatenate(act).astype(np.float32), torch.cat(zs)


def warm_start_states(run, family, agent, per_task: int) -> tuple[np.ndarray, torch.Tensor]:
    """The states and contexts of `warm_start_pairs`: observations [T * per_task, obs_dim] and
    contexts [T * per_task, z]."""
    obs, _, z = warm_start_pairs(run, family, agent, per_task)
    return obs, z


def snapshot_tag(step: int, label: str) -> str:
    """The evaluation tag of the snapshot at `step`, with the label of its planner flags."""
    return f"step{step}" + (f"-{label}" if label else "")


def snapshot_records(run: Path, seed: int, step: int, label: str) -> list[dict]:
    """The stored evaluation records of `seed`'s snapshot at `step` (empty: not evaluated yet).
    `step<N>[-<label>]` holds the seed first evaluated under it, other seeds go to
    `step<N>[-<label>]-seed<S>` (one tag per seed, so none overwrites another); a file is read only
    for this seed's records, so another seed's evaluation under the shared tag does not count."""
    base = snapshot_tag(step, label)
    for tag in (base, f"{base}-seed{seed}"):
        path = run / f"results-{tag}.json"
        if path.exists():
            mine = [r for r in json.loads(path.read_text()) if r.get("seed") == seed]
            if mine:
                return mine
    return []


def evaluate_snapshot(run: Path, seed: int, step: int, warm: list[str], label: str, extra: list[str]) -> tuple[list[dict], float | None]:
    """The records of one snapshot's evaluation of `seed`, and its wall time when it ran now (None: read
    back through `snapshot_records`)."""
    mine = snapshot_records(run, seed, step, label)
    if mine:
        return mine, None
    base = snapshot_tag(step, label)
    tag = base if not (run / f"results-{base}.json").exists() else f"{base}-seed{seed}"
    results = run / f"results-{tag}.json"
    t0 = time.time()
    args = ["evaluate", "--out", str(run), "--seeds", str(seed), "--tag", tag, "--eval.snapshot", str(step), "--eval.warm-starts", *warm, "--quiet", *extra]
    with contextlib.redirect_stdout(sys.stderr):  # the evaluation's own report; stdout keeps this table
        rc = cli(args)
    if rc != 0:
        raise SystemExit(f"evaluation of step {step} failed: metadiffuser {' '.join(args)}")
    return json.loads(results.read_text()), time.time() - t0
