"""Guards that keep CI honest: a broken install fails instead of skipping, and every diagnostic script runs."""

import runpy
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
from conftest import unexpected_skips

BENCH = Path(__file__).resolve().parents[1] / "bench"
HELPERS = {"probe_states.py"}  # a shared helper, not a script


def test_only_the_allowed_skips_pass_the_strict_mode():
    video = SimpleNamespace(nodeid="tests/test_mujoco_pipeline.py::test_rollout_video", longrepr=("f", 1, "Skipped: no OSMesa"))
    module = SimpleNamespace(nodeid="tests/test_metaworld.py", longrepr=("f", 1, "Skipped: could not import 'metaworld'"))
    assert unexpected_skips([video]) == []
    assert unexpected_skips([video, module]) == ["tests/test_metaworld.py: Skipped: could not import 'metaworld'"]


@pytest.mark.parametrize("script", sorted(p.name for p in BENCH.glob("*.py") if p.name not in HELPERS))
def test_every_bench_script_answers_help(script, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [script, "--help"])
    monkeypatch.syspath_prepend(str(BENCH))
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(BENCH / script), run_name="__main__")
    assert done.value.code in (0, None)
    assert "usage" in capsys.readouterr().out.lower()
