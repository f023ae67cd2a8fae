"""`metadiffuser visualize` on a quick run: every figure is a valid, non-empty PNG with the
expected panels, rendered without a display."""

from __future__ import annotations

import json

import matplotlib.image as mpimg
import pytest

from metadiffuser.cli import main


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("vis") / "run"
    assert main(["run", "--preset", "quick", "--out", str(out), "--quiet", "--threads", "1"]) == 0
    return out


def test_visualize_writes_valid_images_and_links_them(quick_run):
    assert main(["visualize", "--out", str(quick_run), "--max-tasks", "4"]) == 0
    summary = json.loads((quick_run / "figures" / "figures.json").read_text())
    assert set(summary["files"]) == {"paths", "plan_vs_real", "contexts", "learning_curves"}
    for rel in summary["files"].values():
        img = mpimg.imread(quick_run / rel)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100 and img.std() > 0.01
    assert set(summary["numbers"]) == {"model_zeta lambda=0.5", "model_zeta lambda=0", "open_loop_gap lambda=0.5", "open_loop_gap lambda=0"}
    report = (quick_run / "report.md").read_text()
    assert "## Figures" in report and "![paths](figures/paths.png)" in report and "| point-robot |" in report
    assert main(["visualize", "--out", str(quick_run), "--max-tasks", "4"]) == 0  # again: one section, not two
    assert (quick_run / "report.md").read_text().count("## Figures") == 1


def test_figures_have_the_expected_panels(quick_run):
    import torch

    from metadiffuser.commands.visualize import _planner_and_z
    from metadiffuser.data.storage import load_datasets
    from metadiffuser.visualization import figures
    from metadiffuser.visualization.recording import record_episodes

    run, cfg, family, planner, z, gen = _planner_and_z(quick_run, 0)
    tasks = family.test_tasks()[:3]
    eps = record_episodes(family, tasks, planner, z[:3], seed=1, generator=gen)
    assert all(len(e.plans) == family.episode_length and e.plans.shape[1:] == (planner.model.horizon, 4) for e in eps)
    from metadiffuser.visualization.recording import replay_open_loop

    ep = eps[0]  # the replay starts where the episode was, and its first action is the one executed
    replay = replay_open_loop(family, ep.task, ep.env_states[3], ep.plans[3][:, 2:])
    assert abs(replay[0] - ep.states[3]).max() < 1e-6 and abs(replay[1] - ep.states[4]).max() < 1e-3
    assert len(figures.point_robot_paths({"a": eps, "b": eps}).axes) == 3
    fig, gaps = figures.plan_vs_real(family, {"x": eps[0], "y": eps[1]}, [0, 5, 10])
    assert len(fig.axes) == 6 and set(gaps) == {"x", "y"} and all(v >= 0 for v in gaps.values())
    warm = {q: load_datasets(run.data, family, tasks, q) for q in ("expert", "random")}
    assert len(figures.context_pca(family, planner, warm, 4, 5, torch.Generator()).axes) == 2 + 1  # + colour bar
    assert len(figures.learning_curves(quick_run / "tb").axes) >= 2
