"""Adding an agent is one module and one registry line: a toy agent (the training data's mean
action, whatever the task) written here against the public seams only, registered in AGENTS, runs
the whole pipeline (collect -> its own stage -> evaluate) through `run_all` at the quick preset.
Its one training stage is locked and skipped when done, as every stage is; its checkpoint is
safetensors + JSON. Only the config's `agent` Literal (what the CLI offers) would still need the
name, and the test passes the config in directly."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from metadiffuser.config import Config
from metadiffuser.evaluation.rollout import BatchPolicy
from metadiffuser.loading import train_data
from metadiffuser.methods import registry
from metadiffuser.methods.specs import AgentSpec
from metadiffuser.pipeline import run_all
from metadiffuser.presets import make_config
from metadiffuser.runs import RunDir, family_of, load_stage_checkpoint, locked
from metadiffuser.runtime import Log
from metadiffuser.stage import StageJob

SECTIONS = ("data",)


@locked("mean_action")
def train(cfg: Config, run: RunDir, seed: int, force: bool = False, log: Log = print, progress: bool = True) -> None:
    job = StageJob(cfg, run, seed, "mean-action", "mean_action", SECTIONS, force, log, progress)
    if not job.pending():
        return
    family, _, by_q = train_data(cfg, run)
    actions = np.concatenate([e.actions for ds in by_q["expert"] for e in ds.episodes])
    job.save({"mean_action": torch.from_numpy(actions.mean(0))}, job.meta(family, 0.0))


class MeanActionAgent:
    def __init__(self, action: np.ndarray):
        self.action = action

    def policy(self, warm: list, episodes_per_task: int, generator: torch.Generator) -> BatchPolicy:
        return lambda obs, t: np.broadcast_to(self.action, (len(obs), len(self.action))).copy()


def load(cfg: Config, run: RunDir, seed: int, device: torch.device) -> MeanActionAgent:
    tensors, _ = load_stage_checkpoint(cfg, run.ckpt(seed, "mean_action"), "mean-action", SECTIONS)
    return MeanActionAgent(tensors["mean_action"].numpy())


TOY = AgentSpec("mean-action", sections=SECTIONS, stages=(("train", train),), load=load, method=lambda cfg: "mean-action")


def test_a_toy_agent_runs_the_whole_pipeline(tmp_path, monkeypatch):
    monkeypatch.setitem(registry.AGENTS, TOY.name, TOY)  # the one registry line
    cfg = dataclasses.replace(make_config("point-robot", "quick"), agent="mean-action", seeds=(0,))  # type: ignore[arg-type]
    cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, warm_starts=("expert",)))
    lines: list[str] = []
    records = run_all(cfg, tmp_path / "toy", log=lines.append, progress=False)
    assert [(r["method"], r["warm_start"], r["seed"]) for r in records] == [("mean-action", "expert", 0)]
    rec = records[0]
    assert np.isfinite(rec["mean_return"]) and rec["mean_return"] < rec["oracle_return"]  # a task-blind policy is below the Oracle
    assert (tmp_path / "toy" / "seed_0" / "mean_action.safetensors").exists()
    assert any(line.startswith("[train] mean-action seed 0") for line in lines)
    lines.clear()
    run_all(cfg, tmp_path / "toy", log=lines.append, progress=False)  # again: the stage sees its checkpoint and skips
    assert any("matches the config; skipping" in line for line in lines) and not any(line.startswith("[train] mean-action") for line in lines)
    assert family_of(cfg).name == "point-robot"
