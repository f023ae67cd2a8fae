"""The whole pipeline on a MuJoCo family (tiny preset, stand-in experts with random weights:
tests never train an expert)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")

from metadiffuser.cli import main  # noqa: E402
from metadiffuser.envs import get_family  # noqa: E402
from metadiffuser.envs.mujoco_base import MujocoFamily  # noqa: E402
from metadiffuser.envs.shipped_experts import (  # noqa: E402
    SquashedGaussianActor,
    save_actor,
    shipped_path,  # noqa: E402
)


def write_standin_experts(root, env: str) -> None:
    family = get_family(env)
    assert isinstance(family, MujocoFamily)  # the families with shipped experts
    for i, role in enumerate(("expert", "medium")):
        torch.manual_seed(i)
        actor = SquashedGaussianActor(family.obs_dim + family.feature_dim, family.act_dim, (16, 16))
        save_actor(shipped_path(env, role, root), actor, {"family": env, "role": role, "step": i})


def quick_args(cmd: str, env: str, out, experts) -> list[str]:
    """A CLI call on the tiny preset with the stand-in experts, one data episode per train task."""
    return [cmd, "--env", env, "--preset", "quick", "--out", str(out), "--quiet", "--data.experts_dir", str(experts), "--data.episodes_per_task", "1", "--threads", "1"]


@pytest.fixture(scope="module")
def cheetah_run(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("cheetah")
    experts = tmp_path / "experts"
    write_standin_experts(experts, "cheetah-vel")
    out = tmp_path / "run"
    args = quick_args("run", "cheetah-vel", out, experts) + ["--eval.warm_starts", "expert"]
    assert main(args) == 0
    return out


def test_quick_pipeline_on_cheetah_vel(cheetah_run):
    out = cheetah_run
    results = json.loads((out / "results.json").read_text())
    assert len(results) == 1 and results[0]["env"] == "cheetah-vel" and np.isfinite(results[0]["mean_return"])
    index = json.loads((out / "data" / "index.json").read_text())
    assert index["calibration"]["medium_source"] == "shipped SAC snapshot"
    assert index["calibration"]["experts"]["expert"]["role"] == "expert"
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["context"]["h"] == 10 and cfg["diffusion"]["horizon"] == 16  # the paper's h and H for Cheetah-Vel


def _figures(out) -> dict:
    return json.loads((out / "figures" / "figures.json").read_text())["files"]


def test_figures_of_a_mujoco_run_need_no_gl(cheetah_run):
    assert main(["visualize", "--out", str(cheetah_run), "--max-tasks", "2", "--max-steps", "60"]) == 0
    files = _figures(cheetah_run)
    assert {"plan_vs_real", "contexts", "learning_curves"} <= set(files) and "paths" not in files and "video" not in files


def test_video_without_a_gl_backend_is_a_one_line_error_after_the_figures(cheetah_run, monkeypatch, capsys):
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    (cheetah_run / "figures" / "figures.json").unlink(missing_ok=True)
    capsys.readouterr()
    assert main(["visualize", "--out", str(cheetah_run), "--max-tasks", "1", "--max-steps", "10", "--video"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "libosmesa6" in err and "MUJOCO_GL=no-such-backend" in err
    assert {"plan_vs_real", "contexts"} <= set(_figures(cheetah_run))  # the figures were written first


def test_rollout_video(cheetah_run):
    from metadiffuser.visualization.video import gl_problem

    problem = gl_problem()
    if problem is not None:
        pytest.skip(problem)
    assert main(["visualize", "--out", str(cheetah_run), "--max-tasks", "2", "--max-steps", "60", "--video"]) == 0
    import imageio.v2 as imageio

    frames = imageio.mimread(cheetah_run / _figures(cheetah_run)["video"])
    assert len(frames) >= 25 and frames[0].shape[-1] in (3, 4) and frames[0].std() > 1


def test_missing_experts_give_a_clear_error(tmp_path):
    out = tmp_path / "run"
    code = main(["collect", "--env", "hopper-param", "--preset", "quick", "--out", str(out), "--data.experts_dir", str(tmp_path / "none")])
    assert code == 2


def test_collect_again_finds_the_data_it_wrote(tmp_path, capsys):
    """PEARL Ant-Dir's settings hold a tuple (healthy_z_range) that the JSON index reads back as
    a list: the comparison must still match, or every rerun and --reuse re-collects."""
    experts = tmp_path / "experts"
    write_standin_experts(experts, "ant-dir-pearl")
    out = tmp_path / "run"
    args = quick_args("collect", "ant-dir-pearl", out, experts) + ["--data.warm_start_episodes", "1"]
    assert main(args) == 0
    written = (out / "data" / "index.json").stat().st_mtime_ns
    capsys.readouterr()
    assert main(args) == 0
    assert "match the config; skipping" in capsys.readouterr().out
    assert (out / "data" / "index.json").stat().st_mtime_ns == written


def test_data_of_other_expert_weights_are_not_taken_and_models_trained_on_them_are_kept(tmp_path, capsys):
    """The data index records a hash of the expert weights: a newly shipped expert re-collects, and
    where models trained on the old data sit in the run, collect refuses (their config hashes do not
    see the family) unless --force, leaving the old data in place."""
    experts = tmp_path / "experts"
    write_standin_experts(experts, "ant-dir-pearl")
    out = tmp_path / "run"
    args = quick_args("collect", "ant-dir-pearl", out, experts) + ["--data.warm_start_episodes", "1"]
    assert main(args) == 0
    first = json.loads((out / "data" / "index.json").read_text())
    torch.manual_seed(9)  # another expert, at the same path
    family = get_family("ant-dir-pearl")
    other = SquashedGaussianActor(family.obs_dim + family.feature_dim, family.act_dim, (16, 16))
    save_actor(shipped_path("ant-dir-pearl", "expert", experts), other, {"family": "ant-dir-pearl", "role": "expert", "step": 0})
    (out / "seed_0").mkdir()
    (out / "seed_0" / "context.safetensors").write_bytes(b"a model trained on the old data")
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "['experts']" in err and "--force" in err
    assert json.loads((out / "data" / "index.json").read_text()) == first
    assert main(args + ["--force"]) == 0
    second = json.loads((out / "data" / "index.json").read_text())
    assert second["settings"]["family"]["experts"]["expert"] != first["settings"]["family"]["experts"]["expert"]
    assert second["settings"]["family"]["experts"]["medium"] == first["settings"]["family"]["experts"]["medium"]
