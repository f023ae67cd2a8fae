"""Which code and which config made a result: the line every published table carries.

A table in docs/results/ is only worth its numbers if a reader can rebuild it, so the experiment
runner stamps each one with the git commit of the source tree it ran from (marked `+dirty` when
that tree had uncommitted changes) and a hash of the full base config.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
import subprocess
from pathlib import Path

from metadiffuser import __version__
from metadiffuser.config import RUNTIME_KEYS, Config
from metadiffuser.config_compat import HASH_ADDED_FIELDS, hash_identity

_SRC = Path(__file__).resolve().parent


def code_revision(src: Path = _SRC) -> str:
    """`<commit>[+dirty]` of the git tree holding `src`, or the package version outside git."""

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(src), *args], capture_output=True, text=True, check=True, timeout=10).stdout.strip()

    try:
        commit = git("rev-parse", "--short=12", "HEAD")
        dirty = bool(git("status", "--porcelain", "--", "."))
    except (OSError, subprocess.SubprocessError):
        return f"metadiffuser {__version__} (not a git checkout)"
    return commit + ("+dirty" if dirty else "")


# the distributions whose versions can move a result: the simulator's contacts change a MuJoCo rollout
# from one patch release to the next (the Ant-Dir expert's test-task return reads 373.8 / 379.4 / 383.4
# under mujoco 3.3.7 / 3.3.0 / 3.3.6), so a shipped model records them
RESULT_LIBRARIES = ("torch", "numpy", "gymnasium", "mujoco", "metaworld", "jax", "sbx-rl", "stable-baselines3")


def library_versions(names: tuple[str, ...] = RESULT_LIBRARIES) -> dict[str, str | None]:
    """{distribution: installed version, or None where it is not installed}, plus Python's."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def config_hash(cfg: Config) -> str:
    """A short hash of every setting of `cfg` that can change a result (not seeds, threads, device: the
    table names its seeds, and the others change only speed or the last float digits)."""
    settings = {k: hash_identity(k, v) if k in HASH_ADDED_FIELDS else v for k, v in cfg.to_json().items() if k not in RUNTIME_KEYS}
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def provenance_line(cfg: Config) -> str:
    """The sentence a results table ends with."""
    return f"Code `{code_revision()}`, base config hash `{config_hash(cfg)}`."
