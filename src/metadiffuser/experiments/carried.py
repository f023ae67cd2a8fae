"""The per-seed records a published table keeps, so that a later run can add to it.

Run folders do not always survive a change of machine, and a table with every system at 3 seeds
costs more core-hours than one sitting has. So `--publish DIR` writes, beside each table,
`DIR/records/<experiment>-<env>.json`: every column's per-seed records, the hash of the config that
made them and the code revision. A later `experiment ... --carry DIR` adds the seeds (and whole
columns, for arms left out with `--arms`) that those records hold and the new run does not, where the
config hash is the new run's own: the same data, models and planner settings, by construction. The
table names every carried seed and the revision that made it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from metadiffuser.checkpoint import atomic_write_text
from metadiffuser.config import Config, with_overrides
from metadiffuser.data.episodes import QUALITIES
from metadiffuser.evaluation.report import RECORD_KEYS, check_records
from metadiffuser.provenance import config_hash

_KEPT = RECORD_KEYS + ("success_rate", "oracle_success_rate", "code")
FORMAT = 1


def records_path(dest: Path, experiment: str, env: str) -> Path:
    return Path(dest) / "records" / f"{experiment}-{env}.json"


def carry_hash(cfg: Config) -> str:
    """The config hash records are carried under. Which warm starts a run evaluates only selects
    records (each names its own), so it is left out: Table 1 run on expert data and Table 2 on all
    three carry into each other."""
    return config_hash(with_overrides(cfg, {"eval.warm_starts": QUALITIES}))


@dataclass(frozen=True)
class ColumnRecords:
    """One column's per-seed records (one per seed and warm start) and the config hash behind them."""

    column: str
    config_hash: str
    records: tuple[dict, ...]

    def to_json(self) -> dict:
        return {"config_hash": self.config_hash, "records": [{k: r[k] for k in _KEPT if k in r} for r in self.records]}


def write_records(path: Path, env: str, columns: list[ColumnRecords]) -> None:
    body = {"format": FORMAT, "env": env, "columns": {c.column: c.to_json() for c in columns}}
    atomic_write_text(Path(path), json.dumps(body, indent=1))


def read_records(path: Path, env: str) -> dict[str, ColumnRecords]:
    """The columns of a records file; a missing file holds none. A file of another env or format, or
    one whose records lack a field, is an error that names it (not a silently shorter table)."""
    path = Path(path)
    if not path.exists():
        return {}
    try:
        body = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON ({e}): restore it from git or drop --carry") from None
    if body.get("format") != FORMAT or body.get("env") != env:
        raise ValueError(f"{path} holds records of format {body.get('format')!r} for env {body.get('env')!r}, not format {FORMAT} for {env!r}")
    out = {}
    for column, entry in body["columns"].items():
        check_records(entry["records"], f"{path}, column {column!r}")
        out[column] = ColumnRecords(column, entry["config_hash"], tuple(entry["records"]))
    return out


def merge(current: list[dict], carried: ColumnRecords | None, want_hash: str, warm_start: str) -> tuple[list[dict], list[dict], str | None]:
    """`current` plus the carried records of `warm_start` for seeds `current` lacks, and which were
    carried; none where the hashes differ, with the reason (so the table can say why a seed is
    missing instead of mixing two configs)."""
    if carried is None:
        return current, [], None
    if carried.config_hash != want_hash:
        return current, [], f"{carried.column}: the published records are of config {carried.config_hash}, this run's is {want_hash}; not carried"
    have = {r["seed"] for r in current}
    extra = [r for r in carried.records if r["warm_start"] == warm_start and r["seed"] not in have]
    return sorted(current + extra, key=lambda r: r["seed"]), extra, None


def carried_text(carried: dict[str, list[dict]], source: str) -> str:
    """The sentence that names every carried seed of the table and the code that made it."""
    parts = []
    for column, recs in carried.items():
        if recs:
            by_code: dict[str, list[int]] = {}
            for r in recs:
                by_code.setdefault(str(r.get("code", "unknown")), []).append(r["seed"])
            parts.append(f"{column} seeds " + "; ".join(f"{sorted(s)} (code `{c}`)" for c, s in by_code.items()))
    return f"\nCarried from {source} (runs made before this one, same config hash): {', '.join(parts)}.\n" if parts else ""
