"""Finished (seed, warm-start) evaluations of a run, kept so that none is redone.

An evaluation is reused only when everything it depends on is unchanged: the evaluation and planner
settings, the agent's config hash, the warm-start data, and the bytes of the seed's model
checkpoints (a retrained model is re-evaluated). Evaluating seeds one run at a time (`run --seeds 1`,
then `--seeds 2`) and then all of them together costs each evaluation once; an interrupted
evaluation keeps what it finished, and a tagged evaluation reuses what the untagged one (or another
tag) already did with the same settings. One file per run, `evaluations.json`, beside results.json.
Code changes are not part of the key: after changing the evaluation code, delete that file.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

from metadiffuser.checkpoint import atomic_write_text
from metadiffuser.config import Config
from metadiffuser.config_compat import eval_identity, planner_identity
from metadiffuser.runs import RunDir

FORMAT = 1


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def model_files(cfg: Config, run: RunDir, seed: int) -> list[Path]:
    """The finished checkpoints of a seed (training states excluded), and the evaluated snapshot."""
    files = sorted(p for p in run.seed_dir(seed).glob("*.safetensors") if not p.name.endswith(".state.safetensors"))
    if cfg.eval.snapshot:
        files.append(run.snapshot(seed, "diffusion", cfg.eval.snapshot))
    return [p for p in files if p.exists()]


def evaluation_keys(cfg: Config, run: RunDir, seed: int, sections: tuple[str, ...]) -> dict[str, str]:
    """{warm start: digest of what that (seed, warm-start) evaluation depends on}; the seed's model files
    and the data index are read once for all its warm starts."""
    index = run.data / "index.json"
    common = {
        "format": FORMAT,
        "seed": seed,
        "eval": eval_identity(asdict(cfg.eval)),
        "planner": planner_identity(asdict(cfg.planner)),
        "config_hash": cfg.section_hash(*sections),
        "data": file_digest(index) if index.exists() else None,
        "models": {p.name: file_digest(p) for p in model_files(cfg, run, seed)},
    }

    def key(warm_start: str) -> str:
        blob = json.dumps({**common, "warm_start": warm_start}, sort_keys=True, default=list).encode()
        return hashlib.sha256(blob).hexdigest()[:24]

    return {q: key(q) for q in cfg.eval.warm_starts}


class EvaluationCache:
    """{key: {"record", "timing"}} in one JSON file. Each `put` re-reads and merges the file under a
    lock before rewriting it atomically, so evaluations of two tags running side by side keep both."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.entries = self._read()

    def _read(self) -> dict[str, dict]:
        if not self.path.exists():
            return {}
        try:
            stored = json.loads(self.path.read_text())
        except json.JSONDecodeError:
            return {}  # a damaged cache costs re-evaluations, never wrong results
        return dict(stored.get("entries", {})) if stored.get("format") == FORMAT else {}

    def get(self, key: str) -> dict | None:
        return self.entries.get(key)

    def put(self, key: str, record: dict, timing: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path.with_name(self.path.name + ".lock"), "a+") as fh:
            try:
                import fcntl

                fcntl.flock(fh, fcntl.LOCK_EX)  # released when the file closes
            except ImportError:  # not POSIX: no locking
                pass
            self.entries = {**self._read(), **self.entries, key: {"record": record, "timing": timing}}
            atomic_write_text(self.path, json.dumps({"format": FORMAT, "entries": self.entries}, indent=1))


def cached_seeds(cfg: Config, run: RunDir, sections: tuple[str, ...]) -> tuple[int, ...]:
    """The run's seeds whose evaluation with cfg's settings is in the cache for every warm start of
    cfg (its models unchanged since): the seeds a results file can show beside the ones asked for at
    no cost, so that a table made with fewer seeds than were evaluated keeps all of them."""
    cache = EvaluationCache(run.root / "evaluations.json")
    if not cache.entries:
        return ()
    found = []
    for seed in run.seed_dirs():
        keys = evaluation_keys(cfg, run, seed, sections)
        if keys and all(cache.get(k) is not None for k in keys.values()):
            found.append(seed)
    return tuple(found)
