"""The headline table: built from the published tables, and the README's copy kept equal to it."""

from pathlib import Path

import pytest

from metadiffuser.experiments.summary import markdown, readme_summary, summary_rows, write_summary

ROOT = Path(__file__).resolve().parents[1]
HEADER = "column,seeds,mean_return,seed_std,oracle_return,fraction_of_oracle,paper_return,paper_fraction\n"


def test_readme_headline_table_is_the_generated_one():
    readme = (ROOT / "README.md").read_text()
    assert readme_summary(readme) == markdown(summary_rows(ROOT / "docs" / "results")), (
        "README's summary block differs from `metadiffuser report --summary docs/results`: regenerate it"
    )


def _main_table(path: Path, values: dict[str, float]) -> None:
    rows = "".join(f"{c},3,{v},1.0,10.0,0,0,0\n" for c, v in values.items())
    path.write_text(HEADER + rows)


def test_rows_pick_the_best_baseline_and_count_the_papers_orderings(tmp_path):
    _main_table(tmp_path / "main-ant-dir.csv", {"FOCAL": 100, "CVAE-Planner": 260, "CORRO": 150, "Prompt-DT": 90, "MetaDiffuser": 250, "Oracle": 300})
    (row,) = summary_rows(tmp_path)
    assert row.best_name == "CVAE-Planner" and row.best.mean == 260
    assert row.reaches_paper  # 250 >= the paper's 247.7
    assert not row.tops_baselines
    # MD >= FOCAL, CORRO, Prompt-DT hold, MD >= CVAE-Planner fails, CORRO >= FOCAL holds
    assert (row.claims_held, row.claims) == (4, 5)
    assert row.paper_best_name == "Prompt-DT" and row.paper_best == 213.2 and row.paper_oracle == 314.4
    text = write_summary(tmp_path)
    assert "on 1 of 1 benchmarks and is at or above every baseline of ours on 0 of 1" in text
    assert (tmp_path / "summary.csv").read_text().startswith("benchmark,metadiffuser")
    assert (tmp_path / "summary.png").stat().st_size > 0


def test_a_table_without_a_needed_column_is_named(tmp_path):
    _main_table(tmp_path / "main-cheetah-vel.csv", {"FOCAL": -80, "MetaDiffuser": -45, "Oracle": -33})
    with pytest.raises(ValueError, match="main-cheetah-vel.csv lacks the column.*CVAE-Planner"):
        summary_rows(tmp_path)
    with pytest.raises(FileNotFoundError, match="no published tables"):
        summary_rows(tmp_path / "empty")


def test_readme_without_markers_is_an_error():
    with pytest.raises(ValueError, match="no generated summary block"):
        readme_summary("# a readme")
