"""The whole pipeline through the CLI with `--preset quick`."""

import json

import pytest
import torch

from metadiffuser.cli import main
from metadiffuser.context.models import ContextModel
from metadiffuser.evaluation.report import RECORD_KEYS
from metadiffuser.presets import make_config


def test_quick_pipeline_end_to_end(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--preset", "quick", "--out", str(out), "--quiet"]) == 0  # how long it takes: bench/, not a test
    for f in ("config.json", "results.json", "report.md", "results.csv", "seed_0/context.safetensors", "seed_0/diffusion.safetensors", "seed_0/diffusion.json", "data/index.json"):
        assert (out / f).exists(), f
    assert any((out / "tb").rglob("events.out.tfevents*"))
    records = json.loads((out / "results.json").read_text())
    assert {r["warm_start"] for r in records} == {"expert", "medium", "random"}
    for r in records:
        assert set(RECORD_KEYS) <= set(r) and r["method"] == "metadiffuser" and r["episodes"] == 10
    assert "| point-robot | metadiffuser | expert |" in capsys.readouterr().out

    first = (out / "results.json").read_bytes()
    # a second run resumes: every stage is found and skipped (the evaluations' cache removed, so they run again)
    (out / "evaluations.json").unlink()
    assert main(["run", "--out", str(out), "--quiet"]) == 0
    assert (out / "results.json").read_bytes() == first  # evaluation is deterministic too
    log = capsys.readouterr().out
    assert "[collect] datasets" in log and "skipping" in log and "[train] " in log

    # an evaluation that dies part-way keeps its finished records and ends as if uninterrupted
    from metadiffuser import pipeline

    real, calls = pipeline.meta_test, {"n": 0}

    def dies_second(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    (out / "evaluations.json").unlink()
    pipeline.meta_test = dies_second
    try:
        assert main(["evaluate", "--out", str(out), "--quiet"]) == 130
    finally:
        pipeline.meta_test = real
    assert (out / "evaluations.json").exists()
    assert main(["evaluate", "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().out.count("kept from an earlier evaluation") == 1
    assert (out / "results.json").read_bytes() == first

    # seeds evaluated one call at a time are not evaluated again together; a retrained model is
    assert main(["evaluate", "--out", str(out), "--quiet", "--tag", "expert", "--eval.warm-starts", "expert"]) == 0
    assert "kept from an earlier evaluation" in capsys.readouterr().out
    ckpt = out / "seed_0" / "diffusion.safetensors"
    saved = ckpt.read_bytes()
    ckpt.write_bytes(saved[:-1] + bytes([saved[-1] ^ 1]))  # other model bytes: another key
    try:
        from metadiffuser.evaluation.cache import evaluation_keys
        from metadiffuser.methods.registry import agent_of
        from metadiffuser.runs import RunDir, load_config

        run = RunDir(out)
        cfg = load_config(run)
        changed = evaluation_keys(cfg, run, 0, agent_of(cfg).sections)["expert"]
    finally:
        ckpt.write_bytes(saved)
    assert changed != evaluation_keys(cfg, run, 0, agent_of(cfg).sections)["expert"]
    # a planner field added later keys old evaluations as before at its old value, and anew at another
    import dataclasses

    from metadiffuser.config_compat import EVAL_ADDED_FIELDS
    from metadiffuser.experiments.jobs import have_results

    lof = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, lower_order_final=True))
    assert evaluation_keys(lof, run, 0, agent_of(lof).sections)["expert"] != evaluation_keys(cfg, run, 0, agent_of(cfg).sections)["expert"]
    records = json.loads(first)
    assert have_results(out / "results.json", cfg) and not have_results(out / "results.json", lof)
    for r in records:
        for k in EVAL_ADDED_FIELDS["planner"]:
            del r["planner"][k]  # as results.json read before the field existed
    (tmp_path / "old.json").write_text(json.dumps(records))
    assert have_results(tmp_path / "old.json", cfg)

    # stage subcommands read the run's config; planner flags go to a tagged report
    assert main(["evaluate", "--out", str(out), "--quiet", "--tag", "lam0", "--planner.lam", "0"]) == 0
    assert (out / "results-lam0.json").exists()

    # a UDiffuser run reuses the datasets and the context model, and trains only the planner
    ud = tmp_path / "ud"
    assert main(["run", "--config", str(out), "--out", str(ud), "--reuse", str(out), "--quiet", "--diffusion.beta", "1"]) == 0
    log = capsys.readouterr().out
    assert "[reuse] datasets" in log and "[reuse] context model of seed 0" in log and "[pretrain]" in log and "skipping" in log
    assert json.loads((ud / "results.json").read_text())[0]["method"] == "udiffuser"


def test_same_seed_same_everything(tmp_path):
    """Two runs from scratch with one config and seed: identical datasets, weights and results.json."""
    from safetensors.torch import load_file

    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assert main(["run", "--preset", "quick", "--out", str(out), "--quiet", "--eval.warm_starts", "expert", "random"]) == 0
    assert (a / "results.json").read_bytes() == (b / "results.json").read_bytes()
    ia, ib = json.loads((a / "data" / "index.json").read_text()), json.loads((b / "data" / "index.json").read_text())
    assert ia == ib
    for name in ("context", "diffusion"):
        ta, tb = load_file(str(a / "seed_0" / f"{name}.safetensors")), load_file(str(b / "seed_0" / f"{name}.safetensors"))
        assert all(torch.equal(ta[k], tb[k]) for k in ta)


def test_cli_errors_are_clear(tmp_path, capsys):
    assert main(["pretrain", "--out", str(tmp_path / "empty"), "--preset", "quick"]) == 2
    assert "collect" in capsys.readouterr().err
    assert main(["train"]) == 2
    assert main(["fly"]) == 2


def test_an_existing_run_is_not_overwritten_by_another_config(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["collect", "--preset", "quick", "--out", str(out)]) == 0
    before = (out / "config.json").read_text()
    assert main(["collect", "--out", str(out), "--data.expert-noise", "0.05"]) == 2
    assert "another config" in capsys.readouterr().err
    assert (out / "config.json").read_text() == before


def test_the_unet_return_model_is_trained_stored_and_steers(tmp_path):
    """--context.reward-arch unet: the U-Net half is fit with the generator, lives in its checkpoint,
    and is what the planner scores candidates and guides with."""
    from metadiffuser.checkpoint import load_checkpoint
    from metadiffuser.diffusion.guidance import WindowReturnGuide
    from metadiffuser.methods.registry import load_agent
    from metadiffuser.runs import RunDir, load_config

    out = tmp_path / "unet"
    assert main(["run", "--preset", "quick", "--out", str(out), "--quiet", "--context.reward-arch", "unet", "--eval.warm_starts", "expert"]) == 0
    tensors, _ = load_checkpoint(out / "seed_0" / "diffusion.safetensors", "diffusion")
    assert any(k.startswith("window_reward.") for k in tensors)
    run = RunDir(out)
    agent = load_agent(load_config(run), run, 0, torch.device("cpu"))
    assert isinstance(agent.planner.scorer, WindowReturnGuide) and agent.planner.window_return is not None
    assert json.loads((out / "results.json").read_text())[0]["method"] == "metadiffuser"


def test_snapshots_of_the_generator_are_kept_and_evaluated(tmp_path, capsys):
    """--snapshot-every keeps the generator during training (return against steps, issue 20): the last
    snapshot is the finished checkpoint, --eval.snapshot evaluates an earlier one, a missing one is named."""
    from metadiffuser.checkpoint import load_checkpoint

    out = tmp_path / "snap"
    args = ["--preset", "quick", "--out", str(out), "--quiet", "--eval.warm_starts", "expert", "--diffusion.steps", "60"]
    assert main(["run", *args, "--snapshot-every", "20"]) == 0
    kept = sorted(p.name for p in (out / "seed_0" / "snapshots").glob("*.safetensors"))
    assert kept == ["diffusion-20.safetensors", "diffusion-40.safetensors", "diffusion-60.safetensors"]
    final, _ = load_checkpoint(out / "seed_0" / "diffusion.safetensors", "diffusion")
    last, meta = load_checkpoint(out / "seed_0" / "snapshots" / "diffusion-60.safetensors", "diffusion")
    assert meta["snapshot_step"] == 60 and all(torch.equal(final[k], last[k]) for k in final)
    raw = {k for k in last if k.startswith("raw.")}  # beside the EMA, each snapshot keeps the raw weights
    assert set(last) == set(final) | raw and {"ema." + k[4:] for k in raw} == {k for k in final if k.startswith("ema.")}
    early, _ = load_checkpoint(out / "seed_0" / "snapshots" / "diffusion-20.safetensors", "diffusion")
    assert not all(torch.equal(final[k], early[k]) for k in final if k.startswith("ema."))

    assert main(["evaluate", "--out", str(out), "--quiet", "--tag", "step20", "--eval.snapshot", "20"]) == 0
    rec = json.loads((out / "results-step20.json").read_text())[0]
    assert rec["snapshot_step"] == 20 and rec["mean_return"] != json.loads((out / "results.json").read_text())[0]["mean_return"]
    assert main(["evaluate", "--out", str(out), "--quiet", "--tag", "step20-raw", "--eval.snapshot", "20", "--eval.weights", "raw"]) == 0
    assert json.loads((out / "results-step20-raw.json").read_text())[0]["weights"] == "raw"
    capsys.readouterr()
    assert main(["evaluate", "--out", str(out), "--quiet", "--tag", "step30", "--eval.snapshot", "30"]) == 2
    err = capsys.readouterr().err
    assert "no plan-generator snapshot at step 30" in err and "20, 40, 60" in err
    assert main(["evaluate", "--out", str(out), "--quiet", "--tag", "raw", "--eval.weights", "raw"]) == 2
    assert "holds no raw weights" in capsys.readouterr().err


def test_hidden_observation_dims_are_invisible_to_the_stored_encoder(tmp_path):
    """--context.hidden-obs: the encoder of a trained run, as loaded for evaluation, ignores those
    observation dims in s and s' and sees every other column; the default keeps older runs' hashes."""
    from metadiffuser.methods.components import context_of
    from metadiffuser.runs import RunDir, load_config

    out = tmp_path / "hidden"
    for stage in ("collect", "pretrain"):
        assert main([stage, "--preset", "quick", "--out", str(out), "--quiet", "--context.hidden-obs", "1"]) == 0
    run = RunDir(out)
    cfg = load_config(run)
    model, _ = context_of(cfg, run, 0, torch.device("cpu"))
    obs, act = model.obs_dim, model.act_dim
    hidden = {1, obs + act + 1 + 1}  # s[1] and s'[1] of the rows (s, a, r, s')
    g = torch.Generator().manual_seed(0)
    w = torch.randn(2, 3, model.h, 2 * obs + act + 1, generator=g)
    with torch.no_grad():
        z = model.encode(w)
        for col in range(w.shape[-1]):
            moved = w.clone()
            moved[..., col] += 3.0
            assert torch.allclose(model.encode(moved), z) == (col in hidden), col
    assert "hidden_obs" not in make_config("point-robot", "quick").section("context")
    assert cfg.section("context")["hidden_obs"] == (1,)
    with pytest.raises(ValueError, match=r"hidden_obs \[7\]"):
        ContextModel(obs, act, 2, hidden_obs=(7,))
