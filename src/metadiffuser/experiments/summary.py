"""The headline table: one row per benchmark, built from the published experiment tables.

Reads `main-<env>.csv` (the six Table 1 families) and `warm-start-metaworld-<task>.csv` (the appendix's
Meta-World table, expert warm-start rows) from a results folder such as `docs/results`, and puts
MetaDiffuser's absolute return beside the best of our baselines, our Oracle and the paper's numbers,
with the paper's orderings (the experiment definitions' claims) checked on our means. Nothing here
is typed in: every number of ours comes from those CSVs, every number of the paper's from
`paper_tables`. `metadiffuser report --summary docs/results` prints it and writes summary.{md,csv,png}.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

from metadiffuser.checkpoint import atomic_write_text
from metadiffuser.experiments.definitions import EXPERIMENTS
from metadiffuser.experiments.paper_tables import ENVS, PAPER, paper_value

METAWORLD = ("metaworld-reach", "metaworld-push", "metaworld-pick-place")
MAIN_BASELINES = ("FOCAL", "CVAE-Planner", "CORRO", "Prompt-DT")
SHORT = {"CVAE-Planner": "CVAE", "Prompt-DT": "PDT", "MetaDiffuser": "MD"}  # figure labels
START, END = "<!-- summary:start -->", "<!-- summary:end -->"  # where the README holds the generated block


@dataclass(frozen=True)
class Benchmark:
    """Where one benchmark's row comes from: its published table and the columns that mean
    MetaDiffuser, its baselines and the Oracle in it."""

    env: str
    experiment: str  # main | warm-start
    ours: str
    baselines: tuple[str, ...]
    paper_has_oracle: bool  # the paper's Table 1 Oracle; its Meta-World table has none

    @property
    def file(self) -> str:
        return f"{self.experiment}-{self.env}.csv"


BENCHMARKS: tuple[Benchmark, ...] = tuple(Benchmark(e, "main", "MetaDiffuser", MAIN_BASELINES, True) for e in ENVS) + tuple(
    Benchmark(e, "warm-start", "MetaDiffuser expert", ("Prompt-DT expert",), False) for e in METAWORLD
)


@dataclass(frozen=True)
class Cell:
    mean: float
    std: float
    seeds: int
    success: float | None = None  # Meta-World: the fraction of test episodes that succeed


def read_table(path: Path) -> dict[str, Cell]:
    """{column: Cell} of one published CSV."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for r in rows:
        out[r["column"]] = Cell(float(r["mean_return"]), float(r["seed_std"]), int(r["seeds"]), _float(r.get("success_rate")))
        if r["column"] != "Oracle" and "oracle_return" in r and "Oracle" not in out:
            out["Oracle"] = Cell(float(r["oracle_return"]), 0.0, int(r["seeds"]), _float(r.get("oracle_success_rate")))
    return out


def _float(v: str | None) -> float | None:
    return None if v in (None, "", "nan") else float(v)


def fmt(v: float | None) -> str:
    """Returns at the precision their scale needs: -4.12, 298.0, 4040."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.2f}" if abs(v) < 10 else f"{v:.1f}" if abs(v) < 1000 else f"{v:.0f}"


@dataclass(frozen=True)
class Row:
    bench: Benchmark
    ours: Cell
    best_name: str
    best: Cell
    oracle: Cell | None
    paper_ours: float | None
    paper_best_name: str | None
    paper_best: float | None
    paper_oracle: float | None
    claims_held: int
    claims: int
    table: dict[str, Cell]  # every column of the benchmark's published table

    @property
    def reaches_paper(self) -> bool:
        return self.paper_ours is not None and self.ours.mean >= self.paper_ours

    @property
    def tops_baselines(self) -> bool:
        return self.ours.mean >= self.best.mean


def benchmark_row(b: Benchmark, table: dict[str, Cell]) -> Row:
    missing = [c for c in (b.ours, *b.baselines) if c not in table]
    if missing:
        raise ValueError(f"{b.file} lacks the column(s) {', '.join(missing)}")
    best_name = max(b.baselines, key=lambda c: table[c].mean)
    paper = PAPER[b.experiment].get(b.env, {})
    paper_base = {c: paper[c] for c in b.baselines if c in paper}
    paper_best_name = max(paper_base, key=lambda c: paper_base[c]) if paper_base else None
    means = {c: cell.mean for c, cell in table.items()}
    claims = [c for c in EXPERIMENTS[b.experiment].claims if set(c.a) | set(c.b) <= set(means)]
    held = sum(c.check(means)[0] for c in claims)
    paper_best = paper_base.get(paper_best_name) if paper_best_name else None
    paper_oracle = paper_value("main", b.env, "Oracle") if b.paper_has_oracle else None
    return Row(
        b, table[b.ours], best_name, table[best_name], table.get("Oracle"), paper_value(b.experiment, b.env, b.ours),
        paper_best_name, paper_best, paper_oracle, held, len(claims), table,
    )


def summary_rows(results: Path) -> list[Row]:
    """One row per benchmark whose table is published in `results` (the others are left out)."""
    rows = []
    for b in BENCHMARKS:
        path = Path(results) / b.file
        if path.exists():
            rows.append(benchmark_row(b, read_table(path)))
    if not rows:
        raise FileNotFoundError(f"no published tables (main-<env>.csv, warm-start-metaworld-<task>.csv) in {results}")
    return rows


def _name(column: str) -> str:
    return column.split(" ")[0]


def markdown(rows: list[Row]) -> str:
    """The headline table and its two counts, as the README shows them."""
    head = (
        "| benchmark | MetaDiffuser (ours) | paper's MetaDiffuser | best baseline (ours) | paper's best baseline | Oracle (ours / paper) | paper's orderings that hold |\n"
        "|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        succ = f", {r.ours.success:.0%} success" if r.ours.success is not None else ""
        mark = " ✓" if r.reaches_paper else ""
        best_succ = f", {r.best.success:.0%}" if r.best.success is not None else ""
        paper_best = f"{_name(r.paper_best_name)} {fmt(r.paper_best)}" if r.paper_best_name else "-"
        oracle = f"{fmt(r.oracle.mean) if r.oracle else '-'} / {fmt(r.paper_oracle)}"
        lines.append(
            f"| {r.bench.env} | **{fmt(r.ours.mean)}** ± {fmt(r.ours.std)} ({r.ours.seeds} seeds{succ}){mark} | {fmt(r.paper_ours)} | "
            f"{_name(r.best_name)} {fmt(r.best.mean)} ({r.best.seeds} seed{'s' if r.best.seeds > 1 else ''}{best_succ}) | {paper_best} | {oracle} | {r.claims_held} of {r.claims} |"
        )
    n = len(rows)
    lines += [
        "",
        f"MetaDiffuser reaches the paper's MetaDiffuser (✓) on {sum(r.reaches_paper for r in rows)} of {n} benchmarks and is at or above "
        f"every baseline of ours on {sum(r.tops_baselines for r in rows)} of {n}. ± is the spread (std) over seeds; Meta-World rows "
        "are the expert warm start against Prompt-DT (the appendix's table has no other baseline and no Oracle: ours is the scripted policy).",
    ]
    return "\n".join(lines)


def write_csv(rows: list[Row], path: Path) -> None:
    cols = ["benchmark", "metadiffuser", "metadiffuser_std", "metadiffuser_seeds", "metadiffuser_success", "paper_metadiffuser", "best_baseline",
            "best_baseline_return", "best_baseline_seeds", "paper_best_baseline", "paper_best_baseline_return", "oracle", "paper_oracle", "claims_held", "claims"]
    lines = [",".join(cols)]
    for r in rows:
        vals = [r.bench.env, r.ours.mean, r.ours.std, r.ours.seeds, r.ours.success, r.paper_ours, _name(r.best_name), r.best.mean, r.best.seeds,
                _name(r.paper_best_name) if r.paper_best_name else None, r.paper_best, r.oracle.mean if r.oracle else None, r.paper_oracle, r.claims_held, r.claims]
        lines.append(",".join("" if v is None else str(v) for v in vals))
    atomic_write_text(path, "\n".join(lines) + "\n")


def plot(rows: list[Row], path: Path) -> None:
    """One panel per benchmark: each system's return, ours beside the paper's."""
    from metadiffuser.visualization.figures import plt, save

    cols = 3
    fig, axes = plt.subplots(math.ceil(len(rows) / cols), cols, figsize=(12, 3.0 * math.ceil(len(rows) / cols)), squeeze=False)
    for ax, r in zip(axes.flat, rows):
        table = r.table
        systems = [*r.bench.baselines, r.bench.ours] + (["Oracle"] if r.oracle else [])
        paper = PAPER[r.bench.experiment].get(r.bench.env, {})
        ours = [table[s].mean if s in table else math.nan for s in systems]
        theirs = [paper.get(s, math.nan) if s != "Oracle" else (r.paper_oracle or math.nan) for s in systems]
        x = range(len(systems))
        ax.bar([i - 0.2 for i in x], ours, 0.4, label="ours")
        ax.bar([i + 0.2 for i in x], theirs, 0.4, label="paper")
        ax.set_xticks(list(x), [SHORT.get(_name(s), _name(s)) for s in systems], fontsize=7)
        ax.set_title(r.bench.env, fontsize=9)
        ax.axhline(0, color="k", lw=0.5)
    for ax in list(axes.flat)[len(rows):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("Mean test return: ours against the paper's (expert warm start)", fontsize=10)
    fig.tight_layout()
    save(fig, path)


def write_summary(results: Path) -> str:
    """Build the summary of `results`, write summary.md / .csv / .png there, return the Markdown."""
    results = Path(results)
    rows = summary_rows(results)
    text = markdown(rows)
    atomic_write_text(results / "summary.md", "# Headline results\n\nGenerated by `metadiffuser report --summary docs/results` from the tables in this folder.\n\n" + text + "\n")
    write_csv(rows, results / "summary.csv")
    plot(rows, results / "summary.png")
    return text


def readme_summary(readme: str) -> str:
    """The summary Markdown the README holds between its markers."""
    if START not in readme or END not in readme:
        raise ValueError(f"the README has no generated summary block ({START} ... {END})")
    return readme.split(START, 1)[1].split(END, 1)[0].strip("\n")
