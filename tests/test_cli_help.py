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


def test_no_two_config_flags_share_a_help_text(capsys):
    """tyro gives a field without a comment of its own the comment of the field block above it, so
    --diffusion.ema-decay once read as the loss weighting's help: each flag must say its own thing."""

    import re

    assert main(["run", "--help"]) == 0
    text = capsys.readouterr().out
    helps: dict[str, list[str]] = {}
    for block in re.split(r"│ --", text)[1:]:
        name, *rest = block.split("\n")
        words = " ".join(line.strip("│ ").strip() for line in rest if line.strip().startswith("│"))
        words = re.sub(r"\(default:.*", "", words).strip()
        if words:
            helps.setdefault(words, []).append(name.split()[0])
    shared = {words[:60]: names for words, names in helps.items() if len(names) > 1 and len(set(n.split(".")[-1] for n in names)) > 1}
    assert not shared, shared
