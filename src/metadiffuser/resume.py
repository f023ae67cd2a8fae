"""Periodic training-state checkpoints, so a killed training loop continues where it stopped.

A state file holds, as safetensors tensors + JSON metadata (nothing pickled): module weights,
optimiser states, the states of the explicit torch generators and of torch's global RNG, and
the number of finished steps. Restoring all of them makes the resumed loop draw the same
batches and noise as an uninterrupted one, so on CPU it ends bit-identical. It also records the
seconds the stage has trained so far, so a stage finished over several processes reports its
whole cost.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import torch
from tqdm.auto import tqdm

from metadiffuser.checkpoint import CheckpointError, load_checkpoint, read_meta, save_checkpoint


def optimizer_tensors(prefix: str, opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], list]:
    """An optimiser's per-parameter state as flat tensors, and its param_groups (JSON-able)."""
    sd = opt.state_dict()
    tensors = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            tensors[f"{prefix}.state.{pid}.{k}"] = v if torch.is_tensor(v) else torch.tensor(v)
    return tensors, sd["param_groups"]


def load_optimizer(prefix: str, opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], groups: list) -> None:
    state: dict[int, dict] = {}
    head = f"{prefix}.state."
    for key, v in tensors.items():
        if key.startswith(head):
            pid, k = key[len(head) :].split(".", 1)
            state.setdefault(int(pid), {})[k] = v
    opt.load_state_dict({"state": state, "param_groups": groups})


class TrainingState:
    """Saves and restores one training loop's state at `path` (kind `train-state`, tagged with
    the config hash of the run, so a state from another config is never resumed)."""

    def __init__(self, path: Path | None, config_hash: str, modules: dict, optimizers: dict, generators: dict, seconds: Callable[[], float] | None = None):
        self.path = Path(path) if path is not None else None
        self.config_hash = config_hash
        self.modules, self.optimizers, self.generators = modules, optimizers, generators
        # the stage's clock (`TrainRuntime.seconds`: earlier processes included), saved with the state
        # so a resumed stage goes on counting; by default the seconds since this state was made
        started = time.time()
        self._seconds = seconds or (lambda: time.time() - started)

    def save(self, step: int, extra: dict | None = None) -> None:
        if self.path is None:
            return
        tensors: dict[str, torch.Tensor] = {}
        groups = {}
        for name, m in self.modules.items():
            tensors.update({f"module.{name}.{k}": v for k, v in m.state_dict().items()})
        for name, opt in self.optimizers.items():
            t, g = optimizer_tensors(f"optim.{name}", opt)
            tensors.update(t)
            groups[name] = g
        for name, g in self.generators.items():
            tensors[f"rng.{name}"] = g.get_state()
        tensors["rng.__global__"] = torch.get_rng_state()
        meta = {
            "kind": "train-state",
            "config_hash": self.config_hash,
            "step": int(step),
            "param_groups": groups,
            "train_seconds": self._seconds(),
            **(extra or {}),
        }
        save_checkpoint(self.path, tensors, meta)

    def load(self) -> int:
        """Restore the saved state if there is one; returns the number of finished steps (0 if none)."""
        if self.path is None or not self.path.exists():
            return 0
        try:
            tensors, meta = load_checkpoint(self.path, "train-state", self.config_hash)
        except CheckpointError as e:
            raise CheckpointError(f"cannot resume: {e}. Delete {self.path} to start this stage afresh") from None
        for name, m in self.modules.items():
            head = f"module.{name}."
            m.load_state_dict({k[len(head) :]: v for k, v in tensors.items() if k.startswith(head)})
        for name, opt in self.optimizers.items():
            load_optimizer(f"optim.{name}", opt, tensors, meta["param_groups"][name])
        for name, g in self.generators.items():
            g.set_state(tensors[f"rng.{name}"])
        torch.set_rng_state(tensors["rng.__global__"])
        return int(meta["step"])

    def clear(self) -> None:
        if self.path is not None:
            clear_state(self.path)


def saved_seconds(path: Path | None) -> float:
    """The training seconds an interrupted stage's state file records (0 without one, or for a
    state written before they were recorded): what the processes before a resume spent."""
    if path is None or not Path(path).exists():
        return 0.0
    try:
        return float(read_meta(Path(path)).get("train_seconds", 0.0))
    except CheckpointError:  # unreadable: resuming will refuse it with the reason
        return 0.0


def clear_state(path: Path) -> None:
    """Remove a training state (once the stage's final checkpoint is written, or to start afresh)."""
    Path(path).unlink(missing_ok=True)
    Path(path).with_suffix(".json").unlink(missing_ok=True)


class StopRequest:
    """Turns Ctrl-C (SIGINT) and SIGTERM (what schedulers and `kill` send) into a request the
    training loop honours at the next step boundary, where the state is consistent: it saves
    and then raises KeyboardInterrupt."""

    SIGNALS = ("SIGINT", "SIGTERM")

    def __init__(self):
        self.requested = False
        self._old: dict = {}

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for name in self.SIGNALS:
                sig = getattr(signal, name)
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.requested:  # a second Ctrl-C stops at once
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def run_steps(total: int, state: TrainingState, save_every: int, step_fn, bar=None) -> None:
    """Run `step_fn(step)` for the steps not yet done, checkpointing every `save_every` steps
    and on Ctrl-C; the state file is left in place until the caller clears it."""
    start = state.load()
    if bar is not None:
        bar.reset(total=total)
        bar.update(start)
    with StopRequest() as stop:
        for step in range(start, total):
            step_fn(step)
            if bar is not None:
                bar.update(1)
            done = step + 1
            if stop.requested:
                state.save(done)
                raise KeyboardInterrupt(f"stopped after step {done}; state saved to {state.path}")
            if save_every > 0 and done % save_every == 0 and done < total:
                state.save(done)


def train_loop(
    desc: str,
    total: int,
    step_fn,
    state: TrainingState,
    save_every: int,
    progress: bool = True,
    writer=None,
    tag: str = "",
    log_every: int = 50,
) -> None:
    """The training loop every stage shares: a progress bar, resumable steps (`run_steps`) and
    the losses that `step_fn(step)` returns (a dict of scalars) shown on the bar and written
    to TensorBoard as `<tag>/<name>` every `log_every` steps and at the last step."""
    bar = tqdm(total=total, desc=desc, disable=not progress, mininterval=1.0)

    def logged_step(step: int) -> None:
        losses = step_fn(step)
        if losses and (step % log_every == 0 or step == total - 1):
            vals = {k: float(v) for k, v in losses.items()}
            bar.set_postfix({k: f"{v:.4g}" for k, v in vals.items()}, refresh=False)
            if writer is not None:
                for k, v in vals.items():
                    writer.add_scalar(f"{tag}/{k}", v, step)

    try:
        run_steps(total, state, save_every, logged_step, bar)
    finally:
        bar.close()


@dataclass(frozen=True)
class TrainRuntime:
    """How a training stage runs, apart from what it learns: the generator its batches and noise
    come from, the device, where losses go (a TensorBoard writer, a progress bar) and where its
    resumable state lives. Every trainer takes one, so the stages share one calling convention."""

    generator: torch.Generator
    device: torch.device
    writer: Any = None
    progress: bool = True
    state_path: Path | None = None
    config_hash: str = ""  # tags the state, so a state from another config is never resumed
    save_every: int = 1000
    # every `snapshot_every` finished steps, `on_snapshot(step, modules)` gets the loop's modules (by
    # their state names, e.g. "ema"), so a stage can keep what its model was at that step
    snapshot_every: int = 0
    on_snapshot: Callable[[int, dict], None] | None = None
    earlier_seconds: float = 0.0  # what the stage trained before this process (`saved_seconds`), for its train_seconds
    started: float = field(default_factory=lambda: time.time())  # when this process's part of the stage began

    def seconds(self) -> float:
        """Seconds the stage has trained so far, over every process it ran in (a resumed stage's
        earlier ones included): what its checkpoint's `train_seconds` records."""
        return self.earlier_seconds + time.time() - self.started

    def state(self, modules: dict, optimizers: dict) -> TrainingState:
        return TrainingState(self.state_path, self.config_hash, modules, optimizers, {"gen": self.generator}, self.seconds)

    def loop(self, desc: str, total: int, step_fn, state: TrainingState, tag: str) -> None:
        every, hook = self.snapshot_every, self.on_snapshot

        def snapshotting(step: int):
            out = step_fn(step)
            if hook is not None and (step + 1) % every == 0:
                hook(step + 1, state.modules)
            return out

        fn = snapshotting if every > 0 and hook is not None else step_fn
        train_loop(desc, total, fn, state, self.save_every, self.progress, self.writer, tag)


class StageBusy(RuntimeError):
    """Another process is running the same stage in the same run directory."""


class StageLock:
    """An exclusive lock on one stage of a run directory (`<stage>.lock` beside its outputs), so two
    processes started on the same run (e.g. two experiments sharing a base) cannot interleave
    training states or results; the OS drops it if the process dies. By default a held lock is an
    error (StageBusy: the other process is doing the same work); `wait=True` queues behind it
    instead, for short steps that every process must take in turn, such as writing a results file."""

    def __init__(self, path: Path, what: str, wait: bool = False, log: Callable[[str], None] | None = None):
        self.path, self.what, self.wait, self.log = Path(path), what, wait, log
        self._fh: IO[str] | None = None

    def __enter__(self) -> StageLock:
        try:
            import fcntl
        except ImportError:  # not POSIX: no locking
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(self.path, "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "?"
            if self.wait:
                if self.log is not None:
                    self.log(f"waiting for {self.what}, held by another process (pid {holder}, lock {self.path})")
                fcntl.flock(fh, fcntl.LOCK_EX)
                return self._hold(fh)
            fh.close()
            raise StageBusy(f"{self.what} is already running in another process (pid {holder}, lock {self.path}); wait for it or stop it") from None
        return self._hold(fh)

    def _hold(self, fh: IO[str]) -> StageLock:
        fh.seek(0)
        fh.truncate()
        fh.write(str(os.getpid()))
        fh.flush()
        self._fh = fh
        return self

    def __exit__(self, *exc) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
