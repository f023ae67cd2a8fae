"""Run-directory bookkeeping: the layout, one-process-per-stage locks, the config guard, the
check that a stage checkpoint matches the config, and reuse of another run's outputs (a training
stage's own prologue and save: `stage.StageJob`).

    <out>/config.json                      the full config of the run
    <out>/data/                            Minari datasets + index.json (collect)
    <out>/seed_<s>/<stage>.safetensors     each stage's checkpoint, .json metadata beside it
    <out>/seed_<s>/<stage>.state.safetensors   the resumable state of a stage in progress
    <out>/tb/                              TensorBoard logs
    <out>/results.json, report.md, results.csv   (evaluate)

Nothing here knows a method: the stages (`pipeline`, `methods/`) call it.
"""

from __future__ import annotations

import functools
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, Concatenate, ParamSpec, TypeVar

import torch

from metadiffuser.checkpoint import CheckpointError, atomic_write_text, load_checkpoint, read_meta
from metadiffuser.config import Config, config_from_json, identity_diff
from metadiffuser.data.episodes import DatasetError
from metadiffuser.data.storage import read_index
from metadiffuser.envs import TaskFamily, get_family
from metadiffuser.resume import StageLock
from metadiffuser.runtime import Log

CONTEXT_SECTIONS = ("data", "context")


class RunDir:
    def __init__(self, root: Path):
        self.root = Path(root)

    @property
    def config(self) -> Path:
        return self.root / "config.json"

    @property
    def data(self) -> Path:
        return self.root / "data"

    def seed_dir(self, seed: int) -> Path:
        return self.root / f"seed_{seed}"

    def seed_dirs(self) -> list[int]:
        """The seeds that have a folder in this run, in order (trained or not)."""
        names = (p.name.removeprefix("seed_") for p in self.root.glob("seed_*") if p.is_dir())
        return sorted(int(n) for n in names if n.isdigit())

    def ckpt(self, seed: int, name: str) -> Path:
        """A stage checkpoint: context, diffusion (the plan generator, CVAE included), prompt_dt."""
        return self.seed_dir(seed) / f"{name}.safetensors"

    def snapshot(self, seed: int, name: str, step: int) -> Path:
        """A stage checkpoint as it was after `step` training steps (`snapshot_every`)."""
        return self.seed_dir(seed) / "snapshots" / f"{name}-{step}.safetensors"

    def snapshots(self, seed: int, name: str) -> list[int]:
        """The training steps at which `name` was kept, in order."""
        steps = (p.stem.rpartition("-")[2] for p in self.seed_dir(seed).glob(f"snapshots/{name}-*.safetensors"))
        return sorted(int(s) for s in steps if s.isdigit())

    def context_ckpt(self, seed: int) -> Path:
        return self.ckpt(seed, "context")

    def state(self, seed: int, stage: str) -> Path:
        """The periodic training state of a stage in progress (removed when the stage is done)."""
        return self.seed_dir(seed) / f"{stage}.state.safetensors"

    def tb(self, name: str) -> Path:
        return self.root / "tb" / name

    def timings(self, tag: str = "") -> Path:
        return self.root / f"timings{'-' + tag if tag else ''}.json"

    def evaluate_lock(self, tag: str = "", seed: int | None = None) -> Path:
        """The lock of one seed's evaluation under `tag`, or (seed None) of writing the results files."""
        return (self.root if seed is None else self.seed_dir(seed)) / f"evaluate{'-' + tag if tag else ''}.lock"

    def results(self, tag: str = "") -> tuple[Path, Path, Path]:
        suffix = f"-{tag}" if tag else ""
        return self.root / f"results{suffix}.json", self.root / f"report{suffix}.md", self.root / f"results{suffix}.csv"


P = ParamSpec("P")
R = TypeVar("R")


def locked(kind: str) -> Callable[[Callable[Concatenate[Config, RunDir, P], R]], Callable[Concatenate[Config, RunDir, P], R]]:
    """Run a stage under a StageLock: one process per (run, stage, seed) at a time. The
    stage keeps its signature (cfg, run, ...), so mypy checks every call through the lock."""

    def deco(fn: Callable[Concatenate[Config, RunDir, P], R]) -> Callable[Concatenate[Config, RunDir, P], R]:
        @functools.wraps(fn)
        def wrapper(cfg: Config, run: RunDir, /, *args: P.args, **kwargs: P.kwargs) -> R:
            if kind == "collect":
                path = run.root / "collect.lock"
            else:
                seed = kwargs.get("seed", args[0] if args else None)
                if not isinstance(seed, int):
                    raise TypeError(f"a locked {kind} stage takes the seed after (cfg, run), got {seed!r}")
                path = run.seed_dir(seed) / f"{kind}.lock"
            with StageLock(path, f"{kind} of {run.root}"):
                return fn(cfg, run, *args, **kwargs)

        return wrapper

    return deco


def config_diff(stored: dict, current: dict, prefix: str = "") -> list[str]:
    """'section.key: checkpoint A, config B' for every leaf that differs."""
    out = []
    for key in sorted(set(stored) | set(current)):
        a, b = stored.get(key, "<absent>"), current.get(key, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_diff(a, b, f"{prefix}{key}.")
        elif json.dumps(a) != json.dumps(b):
            out.append(f"{prefix}{key}: checkpoint {a!r}, config {b!r}")
    return out


def load_stage_checkpoint(cfg: Config, path: Path, kind: str, sections: tuple[str, ...]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """load_checkpoint, with the fields that differ named when the config does not match."""
    try:
        return load_checkpoint(path, kind, cfg.section_hash(*sections))
    except CheckpointError as e:
        if "another config" not in str(e):
            raise
        meta = read_meta(path)
        stored = meta.get("sections") or {n: meta[n] for n in sections if n in meta}
        current = {n: json.loads(json.dumps(cfg.section(n))) for n in stored}
        diff = config_diff(stored, current) or [f"env or a section not recorded in the checkpoint ({', '.join(sections)})"]
        raise CheckpointError(f"{path} was trained with another config; it differs in {'; '.join(diff)}") from None


def save_config(run: RunDir, cfg: Config, force: bool = False) -> None:
    """Write config.json; refuses to replace the config of an existing run with a different one."""
    if run.config.exists() and not force:
        diff = identity_diff(load_config(run), cfg)
        if diff:
            raise ValueError(
                f"{run.root} already holds a run with another config (differs in: {', '.join(diff)}); "
                "use a new --out, `evaluate --tag` for planner settings, or --force to overwrite"
            )
    atomic_write_text(run.config, json.dumps(cfg.to_json(), indent=2))


def load_config(run: RunDir) -> Config:
    if not run.config.exists():
        raise FileNotFoundError(f"no config.json in {run.root}: start the run with `metadiffuser run` or `metadiffuser collect`")
    return config_from_json(json.loads(run.config.read_text()))


def family_of(cfg: Config) -> TaskFamily:
    """The config's task family, using `data.experts_dir` for its experts and `data.train_tasks`
    train tasks when they are given."""
    family = get_family(cfg.env)
    if cfg.data.experts_dir:
        family.use_experts_from(Path(cfg.data.experts_dir))
    if cfg.data.train_tasks:
        family.use_train_tasks(cfg.data.train_tasks)
    return family


def collection_settings(cfg: Config, family: TaskFamily) -> dict:
    """What a collection depends on, as it reads back from the data index (JSON: tuples become
    lists), so comparing it with a stored index finds matching data instead of re-collecting."""
    return json.loads(json.dumps({"family": family.describe(), "data": cfg.section("data")}))


def check_data(run: RunDir) -> None:
    if read_index(run.data) is None:
        raise DatasetError(f"no datasets in {run.data}; run `metadiffuser collect --out {run.root}` first")


def reuse_from(src: Path, run: RunDir, cfg: Config, log: Log = print) -> None:
    """Copy another run's datasets and context models into `run` where they match this config
    (data: same collection settings; context: same data + context hash), so that e.g. a
    UDiffuser or ablation run trains only what differs."""
    src_run = RunDir(src)
    if not src_run.config.exists():
        raise FileNotFoundError(f"--reuse {src}: no run there (no config.json)")
    index = read_index(src_run.data)
    if index is not None and index.get("settings") == collection_settings(cfg, family_of(cfg)) and read_index(run.data) is None:
        shutil.copytree(src_run.data, run.data, dirs_exist_ok=True)
        log(f"[reuse] datasets from {src_run.data}")
    h = cfg.section_hash(*CONTEXT_SECTIONS)
    for seed in cfg.seeds:
        ckpt = src_run.context_ckpt(seed)
        if ckpt.exists() and not run.context_ckpt(seed).exists():
            try:
                load_checkpoint(ckpt, "context", h)
            except CheckpointError:
                continue
            run.seed_dir(seed).mkdir(parents=True, exist_ok=True)
            shutil.copy2(ckpt, run.context_ckpt(seed))
            shutil.copy2(ckpt.with_suffix(".json"), run.context_ckpt(seed).with_suffix(".json"))
            log(f"[reuse] context model of seed {seed} from {ckpt}")
