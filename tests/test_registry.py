"""The method registry: one entry per name the config accepts, and no name comparisons elsewhere."""

from __future__ import annotations

import re
import typing
from pathlib import Path

import pytest

from metadiffuser.config import Config, ContextConfig, DiffusionConfig
from metadiffuser.methods.generators import WINDOW_RETURN
from metadiffuser.methods.registry import AGENTS, ENCODERS, GENERATORS, agent_of, method_name
from metadiffuser.presets import make_config

SRC = Path(__file__).resolve().parents[1] / "src" / "metadiffuser"


def _choices(cls, field: str) -> set[str]:
    return set(typing.get_args(typing.get_type_hints(cls)[field]))


def test_registry_names_are_the_configs_choices():
    assert set(AGENTS) == _choices(Config, "agent")
    assert set(GENERATORS) == _choices(DiffusionConfig, "generator")
    assert set(ENCODERS) == _choices(ContextConfig, "encoder")
    assert set(WINDOW_RETURN) == _choices(ContextConfig, "reward_arch")


def test_every_agent_trains_and_loads():
    for spec in AGENTS.values():
        assert spec.stage("train") is not None and callable(spec.load) and spec.sections


@pytest.mark.parametrize(
    "overrides,name",
    [
        ({}, "metadiffuser"),
        ({"diffusion.beta": 1.0}, "udiffuser"),
        ({"diffusion.generator": "cvae"}, "cvae-planner"),
        ({"agent": "prompt-dt"}, "prompt-dt"),
        ({"agent": "focal"}, "focal"),
        ({"agent": "corro"}, "corro"),
    ],
)
def test_method_names(overrides, name):
    from metadiffuser.config import with_overrides

    assert method_name(with_overrides(make_config("point-robot", "quick"), overrides)) == name


def test_an_unknown_name_is_a_clear_error():
    import dataclasses

    cfg = dataclasses.replace(make_config("point-robot", "quick"), agent="focl")
    with pytest.raises(ValueError, match="unknown agent 'focl'; known: corro, focal, planner, prompt-dt"):
        agent_of(cfg)


def test_method_names_are_compared_only_in_the_registry():
    """A new method is one module and one registry line: nothing else may branch on a name."""
    pattern = re.compile(r"""(\.agent|\.generator|\.encoder|\.reward_arch|\bencoder|\bgenerator|\bagent)\s*(==|!=|\bin\b)\s*[("']""")
    hits = [
        f"{p.relative_to(SRC)}:{i}: {line.strip()}"
        for p in SRC.rglob("*.py")
        if "methods" not in p.parts
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    assert not hits, hits


def test_the_layers_import_only_downwards():
    """pyproject's import-linter contract: envs -> data -> context -> diffusion -> planning -> evaluation ->
    methods -> pipeline -> experiments -> cli, no import loops (imports inside functions count too)."""
    from importlinter.cli import lint_imports

    assert lint_imports(config_filename=str(SRC.parents[1] / "pyproject.toml"), no_cache=True, no_logo=True) == 0


def test_every_family_declares_its_suite():
    """Presets choose their layers by the family's declared suite, never by guessing from its
    episode length or capabilities: each registered family must say which it is."""
    from metadiffuser.envs import available_families, get_family

    suites = {name: getattr(get_family(name), "suite", None) for name in available_families()}
    assert all(s in ("toy", "mujoco", "metaworld") for s in suites.values()), suites
    assert suites["point-robot"] == "toy" and suites["cheetah-vel"] == "mujoco" and suites["metaworld-reach"] == "metaworld"
