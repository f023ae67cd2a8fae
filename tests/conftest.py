"""Shared test data."""

import numpy as np
import pytest
import torch


@pytest.fixture
def reward_shift_tasks() -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Four tasks with the same dynamics s' = s + 0.3 a and reward r = s'_x + c_i, c in (3, 1, -3, -1):
    only the reward tells them apart. Returns (transitions [400, 7] per task, windows [397, 2, 7] per task)."""
    g = torch.Generator().manual_seed(0)
    trans, wins = [], []
    for c in (3.0, 1.0, -3.0, -1.0):
        s, a = torch.randn(400, 2, generator=g), torch.rand(400, 2, generator=g) * 2 - 1
        s2 = s + 0.3 * a
        tr = torch.cat([s, a, s2[:, :1] + c, s2], -1)
        trans.append(tr.numpy())
        wins.append(tr[:398].unfold(0, 2, 1).permute(0, 2, 1).contiguous().numpy())
    return trans, wins


@pytest.fixture
def train_on_reward_shift_tasks(reward_shift_tasks):
    """fit(encoder name, encoder class, objective) -> (the config, the trained context model, z [8, 8]:
    two contexts of 8 windows per task, task-major) on `reward_shift_tasks`."""
    from metadiffuser.config import ContextConfig
    from metadiffuser.context.pretrain import pretrain_context
    from metadiffuser.data.prepare import Ragged
    from metadiffuser.resume import TrainRuntime

    trans, wins = reward_shift_tasks

    def fit(name, encoder, objective):
        cfg = ContextConfig(encoder=name, h=2, z_dim=8, enc_hidden=32, model_hidden=32, max_windows=4, batch_tasks=32, steps=150, lr=3e-3)
        rt = TrainRuntime(torch.Generator().manual_seed(1), torch.device("cpu"), progress=False)
        model = pretrain_context(cfg, Ragged.from_list(wins), Ragged.from_list(trans), 2, 2, rt, encoder=encoder, objective=objective)
        with torch.no_grad():
            z = torch.stack([model.encode(torch.from_numpy(w[None, i * 20 : i * 20 + 8])) for w in wins for i in range(2)]).squeeze(1)
        return cfg, model, z

    return fit



# Skips that a complete `[test]` install may still produce: the rollout video needs an offscreen GL library
# from the system (OSMesa or EGL), which pip cannot install.
ALLOWED_SKIPS = ("test_mujoco_pipeline.py::test_rollout_video",)


def unexpected_skips(reports: list) -> list[str]:
    """`nodeid: reason` of each skip outside ALLOWED_SKIPS."""
    out = []
    for r in reports:
        if any(r.nodeid.endswith(a) for a in ALLOWED_SKIPS):
            continue
        reason = r.longrepr[2] if isinstance(r.longrepr, tuple) else str(r.longrepr)
        out.append(f"{r.nodeid or '(a module)'}: {reason}")
    return out


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session, exitstatus):
    """With METADIFFUSER_STRICT_SKIPS=1 (CI sets it) any other skip fails the run: a broken install
    (mujoco, sbx, metaworld or ray not importable) would otherwise skip whole modules and stay green."""
    import os

    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if os.environ.get("METADIFFUSER_STRICT_SKIPS") != "1" or reporter is None:
        return
    bad = unexpected_skips(reporter.stats.get("skipped", []))
    if bad:
        reporter.write_line(f"METADIFFUSER_STRICT_SKIPS: {len(bad)} unexpected skip(s), failing the run:", red=True)
        for line in bad:
            reporter.write_line(f"  {line}", red=True)
        if exitstatus == 0:
            session.exitstatus = 1
