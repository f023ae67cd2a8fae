"""Every subcommand answers --help with its flags and exit status 0, with or without --out."""

from __future__ import annotations

import pytest

from metadiffuser.cli import main

SUBCOMMANDS = [
    ("run", "--diffusion.beta"),
    ("collect", "--data.episodes-per-task"),
    ("pretrain", "--context.h"),
    ("train", "--diffusion.horizon"),
    ("evaluate", "--planner.omega"),
    ("report", "--tag"),
    ("experiment", "NAME"),
    ("experiment main", "--planner.lam"),
    ("bench", "--settings"),
    ("visualize", "--video"),
    ("expert", "train|train-tasks|distill|export"),
    ("expert train-tasks", "--tasks"),
    ("expert train", "--backend"),
    ("expert export", "--rerank"),
]


@pytest.mark.parametrize("with_out", [False, True])
@pytest.mark.parametrize("cmd,flag", SUBCOMMANDS)
def test_help_exits_zero_and_lists_flags(cmd, flag, with_out, tmp_path, capsys):
    out = ["--out", str(tmp_path / "run")] if with_out else []
    assert main([*cmd.split(), *out, "--help"]) == 0
    text = capsys.readouterr().out
    assert flag in text and "required" not in text
    assert not (tmp_path / "run").exists()  # asking for help writes nothing


def test_top_level_help():
    assert main(["--help"]) == 0
