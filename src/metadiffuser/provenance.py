"""Which code and which config made a result: the line every published table carries.

A table in docs/results/ is only worth its numbers if a reader can rebuild it, so the experiment
runner stamps each one with the git commit of the source tree it ran from (marked `+dirty` when
that tree had uncommitted changes) and a hash of the full base config.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
from pathlib import Path

from metadiffuser import __version__
from metadiffuser.config import RUNTIME_KEYS, Config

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


def config_hash(cfg: Config) -> str:
    """A short hash of every setting of `cfg` that can change a result (not seeds, threads, device: the
    table names its seeds, and the others change only speed or the last float digits)."""
    settings = {k: v for k, v in cfg.to_json().items() if k not in RUNTIME_KEYS}
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def provenance_line(cfg: Config) -> str:
    """The sentence a results table ends with."""
    return f"Code `{code_revision()}`, base config hash `{config_hash(cfg)}`."
