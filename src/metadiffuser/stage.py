"""One training stage's bookkeeping, written once for every agent: `StageJob`.

Every stage that trains a model does the same around its own training: find its checkpoint, skip
when that checkpoint already holds this config's result (and refuse to overwrite another config's),
hash the config sections it depends on, open a resumable runtime (TensorBoard writer, periodic
state, a clock that counts a resumed stage's earlier processes), and save tensors + JSON metadata
that say what made them. A stage body builds one StageJob and keeps only what is its own.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch

from metadiffuser.checkpoint import CheckpointError, save_checkpoint
from metadiffuser.config import Config
from metadiffuser.envs import TaskFamily
from metadiffuser.resume import TrainRuntime, clear_state, saved_seconds
from metadiffuser.runs import RunDir, load_stage_checkpoint
from metadiffuser.runtime import Log, resolve_device, tb_writer


@dataclass(frozen=True)
class StageJob:
    """One stage of one seed: `kind` is its checkpoint's kind (what a loader asks for), `name` its
    file under seed_<s>/ (a TD agent's context model is "context" kind under its own name),
    `sections` the config sections its result depends on, `label` the CLI stage in its log lines."""

    cfg: Config
    run: RunDir
    seed: int
    kind: str
    name: str
    sections: tuple[str, ...]
    force: bool = False
    log: Log = print
    progress: bool = True
    label: str = "train"

    @property
    def ckpt(self) -> Path:
        return self.run.ckpt(self.seed, self.name)

    @functools.cached_property
    def config_hash(self) -> str:
        return self.cfg.section_hash(*self.sections)

    def pending(self) -> bool:
        """False (and a log line) when the checkpoint already holds this config's result; a
        checkpoint of another config is never silently overwritten (the run directory's config
        guard normally stops that earlier)."""
        if self.force or not self.ckpt.exists():
            return True
        try:
            load_stage_checkpoint(self.cfg, self.ckpt, self.kind, self.sections)
        except CheckpointError as e:
            raise CheckpointError(f"{e}. Use another --out, or --force to replace it") from None
        self.log(f"[{self.label}] {self.ckpt} matches the config; skipping")
        return False

    @contextmanager
    def training(self, generator: torch.Generator, state: str | None = None) -> Iterator[TrainRuntime]:
        """The runtime of the stage's training (or of a model it trains first, under `state`): its
        TensorBoard writer (closed afterwards) and its resumable state, started afresh with `force`
        and removed only when the body finished, so a failure leaves the state to resume from. Its
        clock starts with what a resumed stage trained before, so `rt.seconds()` counts every
        process the stage ran in."""
        name = state or self.name
        path = self.run.state(self.seed, name)
        if self.force:
            clear_state(path)
        writer = tb_writer(self.run.tb(f"seed_{self.seed}/{name}"))
        earlier = saved_seconds(path)
        try:
            yield TrainRuntime(generator, resolve_device(self.cfg.device), writer, self.progress, path, self.config_hash, self.cfg.save_every, earlier_seconds=earlier)
        finally:
            writer.close()
        clear_state(path)

    def meta(self, family: TaskFamily, train_seconds: float, **extra: object) -> dict:
        """The JSON metadata every stage checkpoint carries: what made it, with which config and how
        long it trained (`train_seconds`: the runtime's `rt.seconds()`)."""
        return {
            "kind": self.kind,
            "config_hash": self.config_hash,
            "env": self.cfg.env,
            "seed": self.seed,
            "obs_dim": family.obs_dim,
            "act_dim": family.act_dim,
            **extra,
            "sections": {n: self.cfg.section(n) for n in self.sections},
            "train_seconds": train_seconds,
        }

    def save(self, tensors: dict[str, torch.Tensor], meta: dict, path: Path | None = None) -> None:
        """Write the checkpoint (or, with `path`, a snapshot of it); the finished one is logged."""
        save_checkpoint(path or self.ckpt, tensors, meta)
        if path is None:
            self.log(f"[{self.label}] {self.kind} seed {self.seed}: {meta['train_seconds']:.1f}s -> {self.ckpt}")
