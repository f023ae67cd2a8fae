"""Guards that keep CI honest: a broken install fails instead of skipping, and every diagnostic script runs."""

import runpy
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
from conftest import unexpected_skips

BENCH = Path(__file__).resolve().parents[1] / "bench"
SCRIPTS = sorted(str(p.relative_to(BENCH)) for p in BENCH.rglob("*.py"))


def test_only_the_allowed_skips_pass_the_strict_mode():
    video = SimpleNamespace(nodeid="tests/test_mujoco_pipeline.py::test_rollout_video", longrepr=("f", 1, "Skipped: no OSMesa"))
    module = SimpleNamespace(nodeid="tests/test_metaworld.py", longrepr=("f", 1, "Skipped: could not import 'metaworld'"))
    assert unexpected_skips([video]) == []
    assert unexpected_skips([video, module]) == ["tests/test_metaworld.py: Skipped: could not import 'metaworld'"]


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_bench_script_answers_help(script, monkeypatch, capsys):
    """Every script in bench/ is a diagnostic that runs on its own: its shared helpers live in the
    library (metadiffuser.diagnostics), none imports another script."""
    monkeypatch.setattr(sys, "argv", [script, "--help"])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(BENCH / script), run_name="__main__")
    assert done.value.code in (0, None)
    assert "usage" in capsys.readouterr().out.lower()


def test_bench_scripts_import_no_other_script_and_no_private_name():
    import re

    bad = []
    for rel in SCRIPTS:
        text = (BENCH / rel).read_text()
        stems = {Path(s).stem for s in SCRIPTS} - {"__init__"}
        for m in re.finditer(r"^from ([\w.]+) import ([^\n]+)$", text, re.M):
            if m.group(1) in stems or any(name.strip().startswith("_") for name in m.group(2).split(",")):
                bad.append(f"{rel}: {m.group(0)}")
        bad += [f"{rel}: sys.path edit" for _ in re.finditer(r"sys\.path\.(insert|append)", text)]
    assert not bad, bad
