"""Checkpoints load safely and refuse the wrong config; configs round-trip and reject typos."""

import json

import pytest
import torch

from metadiffuser.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from metadiffuser.config import config_from_json, make_config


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
