"""Result records and the Markdown/CSV tables made from them."""

from __future__ import annotations

import csv
import io
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from metadiffuser.checkpoint import atomic_write_text

RECORD_KEYS = ("env", "method", "warm_start", "seed", "mean_return", "std_return", "episodes", "oracle_return")


def make_record(env: str, method: str, warm_start: str, seed: int, returns: np.ndarray, oracle: np.ndarray, **extra: object) -> dict:
    r = np.asarray(returns, dtype=float).reshape(-1)
    return {
        "env": env,
        "method": method,
        "warm_start": warm_start,
        "seed": int(seed),
        "mean_return": float(r.mean()),
        "std_return": float(r.std()),
        "episodes": int(r.size),
        "oracle_return": float(np.mean(oracle)),
        **extra,
    }


def fraction_of_oracle(mean: float, oracle: float) -> float:
    """mean / oracle for positive returns; oracle / mean for negative ones (the paper's
    Cheetah-Vel: 32.4 / 45.9 = 0.71); nan where the signs make it meaningless."""
    if oracle > 0:
        return mean / oracle
    if oracle < 0 and mean < 0:
        return oracle / mean
    return float("nan")


def write_results(path: Path, records: list[dict]) -> None:
    atomic_write_text(Path(path), json.dumps(records, indent=2))


def read_results(path: Path) -> list[dict]:
    recs = json.loads(Path(path).read_text())
    check_records(recs, str(path))
    return recs


def check_records(recs: list[dict], where: str) -> None:
    """Every record has the fields tables read; `where` names the file (and column) in the error."""
    for r in recs:
        missing = set(RECORD_KEYS) - set(r)
        if missing:
            raise ValueError(f"{where}: a result record lacks {sorted(missing)}")


def summarize(records: list[dict], label_keys: tuple[str, ...] = ("env", "method", "warm_start")) -> list[dict]:
    """Group records by `label_keys`; the std is over every episode of every seed (pooled)."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        groups[tuple(r.get(k) for k in label_keys)].append(r)
    rows = []
    for key, recs in groups.items():
        n = np.array([r["episodes"] for r in recs], dtype=float)
        m = np.array([r["mean_return"] for r in recs])
        s = np.array([r["std_return"] for r in recs])
        mean = float((n * m).sum() / n.sum())
        var = float((n * (s**2 + (m - mean) ** 2)).sum() / n.sum())
        oracle = float(np.mean([r["oracle_return"] for r in recs]))
        row = {
            **dict(zip(label_keys, key)),
            "seeds": len(recs),
            "episodes": int(n.sum()),
            "mean_return": mean,
            "std_return": var**0.5,
            "seed_std": float(m.std()),
            "oracle_return": oracle,
            "fraction_of_oracle": fraction_of_oracle(mean, oracle),
        }
        if all("success_rate" in r for r in recs):  # Meta-World
            row["success_rate"] = float((n * np.array([r["success_rate"] for r in recs])).sum() / n.sum())
            row["oracle_success_rate"] = float(np.mean([r["oracle_success_rate"] for r in recs]))
        rows.append(row)
    return rows


def summary_columns(rows: list[dict]) -> list[str]:
    """SUMMARY_COLUMNS, plus the success rates where every row has them."""
    extra = ["success_rate", "oracle_success_rate"] if rows and all("success_rate" in r for r in rows) else []
    return SUMMARY_COLUMNS + extra


def markdown_table(rows: list[dict], columns: list[str]) -> str:
    def fmt(v: object) -> str:
        if isinstance(v, float):
            return "-" if math.isnan(v) else f"{v:.3f}"  # NaN: a value the source does not have (no paper number)
        return str(v)

    out = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    out += ["| " + " | ".join(fmt(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(out)


def csv_table(rows: list[dict], columns: list[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def print_table(text: str, rows: list[dict], prefix: Path | None, title: str) -> None:
    """A bench script's table: print `text` (its Markdown) and, with `prefix`, publish it as
    PREFIX.csv (the rows, columns in their order) and PREFIX.md (`# title` over `text`)."""
    print(text)
    if prefix is None:
        return
    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    with prefix.with_suffix(".csv").open("w", newline="") as f:
        f.write(csv_table(rows, list(rows[0])))
    prefix.with_suffix(".md").write_text(f"# {title}\n\n{text}\n")


SUMMARY_COLUMNS = ["env", "method", "warm_start", "seeds", "episodes", "mean_return", "std_return", "seed_std", "oracle_return", "fraction_of_oracle"]


def report_markdown(
    env: str, preset: str, seeds: list[int], episodes_per_task: int, n_test: int, table: str, solver: str, ms_per_step: float, results_name: str, tag: str = ""
) -> str:
    """The text of a run's report.md around its results table."""
    return (
        f"# MetaDiffuser results: {env}{' (' + tag + ')' if tag else ''}\n\n"
        f"Preset `{preset}`, seeds {seeds}, {episodes_per_task} episodes per test task "
        f"and seed, {n_test} test tasks. Mean and std over tasks, episodes and seeds.\n\n"
        f"{table}\n\nPlanner: {solver}, {ms_per_step:.1f} ms per env step (all test episodes in one batch).\n\n"
        f"Config: `config.json` in this folder; per-record planner settings in `{results_name}`.\n"
    )
