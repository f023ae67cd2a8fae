"""SIGKILL during training, at several points, then resume: the final weights equal those of an
uninterrupted run, and every file in the run directory stays readable."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file

from metadiffuser.cli import main

STEPS = ["--context.steps", "240", "--diffusion.steps", "240", "--save_every", "20", "--threads", "1"]


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from metadiffuser.cli import main; sys.exit(main(sys.argv[1:]))", *args]


def _kill_during(cmd: list[str], state: Path, rng: np.random.Generator, signals: list[int]) -> dict:
    """Start `cmd` and send it each signal a random moment after its state file next changes,
    restarting it each time; then let it finish. Returns how many signals landed while it was
    still running. Ctrl-C (SIGINT) must end it cleanly with exit code 130."""
    landed: dict[int, int] = {}
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for sig in signals:
        before = state.stat().st_mtime_ns if state.exists() else 0
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        deadline = time.time() + 60
        while time.time() < deadline and proc.poll() is None:
            if state.exists() and state.stat().st_mtime_ns != before:
                break
            time.sleep(0.01)
        time.sleep(float(rng.uniform(0.0, 0.25)))
        if proc.poll() is None:
            os.kill(proc.pid, sig)
            landed[sig] = landed.get(sig, 0) + 1
            code = proc.wait()
            assert code == (130 if sig == signal.SIGINT else -signal.SIGKILL)
        proc.wait()
    assert subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env).returncode == 0
    return landed


def _all_files_readable(root: Path) -> None:
    """Every checkpoint and JSON file parses (a kill mid-write leaves at most a stray *.tmp)."""
    import json

    for p in root.rglob("*.safetensors"):
        load_file(str(p))
    for p in root.rglob("*.json"):
        json.loads(p.read_text())


def test_sigkill_at_random_points_then_resume_is_bit_identical(tmp_path):
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    assert main(["collect", "--preset", "quick", "--out", str(ref), "--quiet", *STEPS]) == 0
    shutil.copytree(ref, cut)
    for stage in ("pretrain", "train"):
        assert main([stage, "--out", str(ref), "--quiet", *STEPS]) == 0
    rng = np.random.default_rng(0)
    kills_landed = 0
    K, C = signal.SIGKILL, signal.SIGINT
    for stage, kills in (("pretrain", [K, K, C]), ("train", [K, K, C, K])):
        name = "context" if stage == "pretrain" else "diffusion"
        state = cut / "seed_0" / f"{name}.state.safetensors"
        kills_landed += _kill_during(_cli(stage, "--out", str(cut), "--quiet", *STEPS), state, rng, kills).get(K, 0)
        assert not state.exists()  # cleared once the stage's checkpoint is written
    assert kills_landed >= 5  # SIGKILLs that hit a running training, each at another point
    for name in ("context", "diffusion"):
        a, b = load_file(str(ref / "seed_0" / f"{name}.safetensors")), load_file(str(cut / "seed_0" / f"{name}.safetensors"))
        assert a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]), (name, k)
    _all_files_readable(cut)
