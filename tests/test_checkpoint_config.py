"""Checkpoints load safely and refuse the wrong config; configs round-trip and reject typos."""

import dataclasses
import json

import pytest
import torch

from metadiffuser.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from metadiffuser.config import config_from_json
from metadiffuser.presets import make_config


def test_checkpoint_roundtrip_and_refusals(tmp_path):
    p = tmp_path / "m.safetensors"
    save_checkpoint(p, {"w": torch.arange(3.0)}, {"kind": "context", "config_hash": "abc"})
    t, meta = load_checkpoint(p, "context", "abc")
    assert torch.equal(t["w"], torch.arange(3.0)) and json.loads((tmp_path / "m.json").read_text())["kind"] == "context"
    with pytest.raises(CheckpointError, match="another config"):
        load_checkpoint(p, "context", "xyz")
    with pytest.raises(CheckpointError, match="expected 'diffusion'"):
        load_checkpoint(p, "diffusion")
    (tmp_path / "bad.safetensors").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(tmp_path / "bad.safetensors", "context")
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "none.safetensors", "context")


def test_config_json_roundtrip_and_unknown_keys():
    cfg = make_config("point-robot", "cpu")
    assert config_from_json(json.loads(json.dumps(cfg.to_json()))) == cfg
    d = cfg.to_json()
    d["planner"]["lamda"] = 1.0
    with pytest.raises(ValueError, match="lamda"):
        config_from_json(d)
    with pytest.raises(ValueError, match="unknown preset"):
        make_config("point-robot", "huge")
    assert cfg.section_hash("diffusion") != make_config("point-robot", "quick").section_hash("diffusion")


def test_the_context_hash_reads_only_its_encoders_own_fields():
    """A learned encoder's hash ignores CORRO's and FOCAL's fields, so CORRO's default anchors could
    change to pooled without retraining any other run; a CORRO encoder's hash sees them, and at
    CORRO's recorded anchors (the field's neutral value) it is the hash of runs made before the field."""
    base = make_config("point-robot", "cpu")

    def ctx(**kw):
        return dataclasses.replace(base, context=dataclasses.replace(base.context, **kw))

    assert base.context.corro_anchor == "pooled" and base.context.corro_negatives_of == "positive"
    assert ctx(corro_anchor="real", focal_beta=2.0).section_hash("data", "context") == base.section_hash("data", "context")
    assert ctx(encoder="corro", corro_anchor="real").section_hash("context") != ctx(encoder="corro").section_hash("context")
    assert "corro_anchor" not in ctx(encoder="corro", corro_anchor="real").section("context")
    assert ctx(encoder="corro").section("context")["corro_anchor"] == "pooled"
    assert ctx(encoder="focal", focal_beta=2.0).section_hash("context") != ctx(encoder="focal").section_hash("context")
    assert "focal_beta" not in ctx(encoder="corro", focal_beta=2.0).section("context")


def test_a_config_json_written_before_a_field_reads_it_at_its_neutral_value():
    """A CORRO run's config.json from before `corro_anchor` / `corro_negatives_of` existed was trained
    with recorded anchors and the anchor's negatives: it must read back as that (not as today's
    defaults), so its checkpoints match and `evaluate --out RUN` works on it."""
    base = make_config("ant-dir", "cpu")
    old = dataclasses.replace(base, agent="corro", context=dataclasses.replace(base.context, encoder="corro", corro_anchor="real", corro_negatives_of="anchor"))
    d = json.loads(json.dumps(old.to_json()))
    del d["context"]["corro_anchor"], d["context"]["corro_negatives_of"], d["eval"]["weights"]
    back = config_from_json(d)
    assert (back.context.corro_anchor, back.context.corro_negatives_of) == ("real", "anchor")
    assert back == old  # eval.weights' neutral value is its default ("ema")
    today = dataclasses.replace(old, context=dataclasses.replace(old.context, corro_anchor="pooled", corro_negatives_of="positive"))
    assert back.section_hash("data", "context") == old.section_hash("data", "context") != today.section_hash("data", "context")
    d["context"]["corro_anchor"] = "pooled"  # a field the file has keeps the file's value
    assert config_from_json(d).context.corro_anchor == "pooled"


def test_a_run_written_before_a_field_still_matches_todays_config_where_the_field_does_not_act(tmp_path):
    """An old MetaDiffuser run lacks CORRO's and the TD agents' late fields; it reads them at their neutral
    values, which differ from today's defaults, yet today's config is the same run (the guard compares
    identities, and a planner reads neither CORRO's fields nor the td section). An old CORRO run (the
    agent, whose own encoder is CORRO whatever `context.encoder` says, or Ours+CORRO) differs from
    today's CORRO defaults, and an old FOCAL run from today's td.z_norm; the guard says where."""
    from metadiffuser.runs import RunDir, save_config

    cases = (("planner", "learned", None), ("corro", "learned", "context, td"), ("planner", "corro", "context"), ("focal", "learned", "td"))
    for agent, encoder, differs in cases:
        today = make_config("point-robot", "cpu")
        today = dataclasses.replace(today, agent=agent, context=dataclasses.replace(today.context, encoder=encoder))
        d = json.loads(json.dumps(today.to_json()))
        del d["context"]["corro_anchor"], d["context"]["corro_negatives_of"], d["td"]["z_norm"]
        run = RunDir(tmp_path / f"{agent}-{encoder}")
        run.root.mkdir()
        run.config.write_text(json.dumps(d))
        if differs is None:
            save_config(run, dataclasses.replace(today, seeds=(0, 1)))
            assert json.loads(run.config.read_text())["seeds"] == [0, 1]
        else:
            with pytest.raises(ValueError, match=f"another config \\(differs in: {differs}\\)"):
                save_config(run, today)
            assert json.loads(run.config.read_text()) == d  # nothing written over


@pytest.mark.parametrize("preset", ["quick", "cpu", "paper"])
def test_every_family_preset_builds_a_working_planner_network(preset):
    """Each env x preset gives a U-Net whose horizon fits its levels, and the paper's per-env knobs."""
    pytest.importorskip("mujoco")
    from metadiffuser.diffusion.train import build_noise_model
    from metadiffuser.envs import available_families, get_family
    from metadiffuser.presets import PAPER_SETTINGS

    for env in available_families():
        cfg = make_config(env, preset)
        fam = get_family(env)
        net = build_noise_model(cfg.diffusion, fam.obs_dim, fam.act_dim, cfg.context.z_dim)
        x = torch.zeros(2, cfg.diffusion.horizon, fam.obs_dim + fam.act_dim)
        assert net(x, torch.zeros(2, dtype=torch.long), torch.zeros(2, cfg.context.z_dim)).shape == x.shape
        if preset != "quick" and env in PAPER_SETTINGS:
            ps = PAPER_SETTINGS[env]
            assert (cfg.context.h, cfg.diffusion.horizon, cfg.diffusion.beta, cfg.planner.omega, cfg.planner.lam) == (
                ps.h, ps.horizon, ps.beta, ps.omega, ps.lam
            ), env


def test_dynamics_families_give_corro_sets_of_8_in_every_preset_and_other_encoders_no_new_hash():
    """CORRO's set size is the family's (8 where tasks differ in dynamics alone, else 1) in every
    preset; the planner's and FOCAL's context hashes do not read it, so their runs are kept."""
    for preset in ("quick", "cpu", "paper"):
        for env, size in (("hopper-param", 8), ("walker-param", 8), ("walker-param-pearl", 8), ("ant-dir", 1), ("cheetah-vel", 1), ("point-robot", 1), ("metaworld-push", 1)):
            cfg = make_config(env, preset)
            assert cfg.context.corro_set_size == size, (env, preset)
            assert cfg.context.targets_per_task >= 2 * size  # the anchor's and the positive's sets
    hopper = make_config("hopper-param", "cpu")

    def ctx(encoder, size):
        return dataclasses.replace(hopper, context=dataclasses.replace(hopper.context, encoder=encoder, corro_set_size=size))

    for encoder in ("learned", "focal"):
        assert ctx(encoder, 8).section_hash("data", "context") == ctx(encoder, 1).section_hash("data", "context")
    assert ctx("corro", 8).section_hash("context") != ctx("corro", 1).section_hash("context")
