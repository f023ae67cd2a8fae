"""What an expert's training run was made with: one record per process that trained it.

A run trained over several processes (stopped and resumed) may span code revisions and library
versions; each process appends its own record to `processes.jsonl` when it starts, and the export
copies them, with the wall time read off `progress.jsonl`, into the shipped expert's metadata.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from metadiffuser.provenance import code_revision, library_versions


def record_process(out: Path, step: int) -> None:
    """Append this process's code revision and library versions (it starts at `step`)."""
    rec = {"started_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "started_step": int(step), "code_revision": code_revision(), "library_versions": library_versions()}
    with (Path(out) / "processes.jsonl").open("a") as f:
        f.write(json.dumps(rec) + "\n")


def read_processes(out: Path) -> list[dict]:
    path = Path(out) / "processes.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def wall_seconds(progress: list[dict]) -> float:
    """Training wall time over every process, from the progress records: each process's `seconds`
    count from its own start, so a drop marks a resume and the last value before it closes a segment
    (time after a process's last evaluation is not counted)."""
    total, last = 0.0, 0.0
    for rec in progress:
        s = float(rec.get("seconds", 0.0))
        if s < last:
            total += last
        last = s
    return total + last


def training_provenance(out: Path, progress: list[dict]) -> dict:
    """The metadata a shipped expert carries about its training."""
    return {"training_wall_seconds": round(wall_seconds(progress), 1), "training_processes": read_processes(out), "exported_by": code_revision()}
