"""The planner: batched CFG equals two separate passes; UDiffuser ignores the context; pinning."""

import numpy as np
import torch

from metadiffuser.config import PlannerConfig
from metadiffuser.context.models import ContextModel
from metadiffuser.data.normalizer import Normalizer, TrajectoryNormalizers
from metadiffuser.diffusion.guidance import cfg_combine
from metadiffuser.diffusion.process import GaussianDiffusion
from metadiffuser.nn.temporal_unet import TemporalUnet
from metadiffuser.planning.planner import Planner
from metadiffuser.resume import TrainRuntime


def _planner(conditional=True, **kw):
    torch.manual_seed(0)
    unet = TemporalUnet(4, 4, context_dim=8, dim=8, dim_mults=(1, 2)).eval()
    ctx = ContextModel(2, 2, h=2, z_dim=8, enc_hidden=16, model_hidden=16).eval()
    norms = TrajectoryNormalizers(Normalizer(np.zeros(2), np.full(2, 0.5)), Normalizer(np.zeros(2), np.ones(2)), Normalizer([0.0], [1.0]))
    cfg = PlannerConfig(**{"n_candidates": 3, "omega": 1.5, **kw})
    return Planner(unet, GaussianDiffusion(5), norms, ctx, cfg, 2, 2, conditional=conditional)


def test_batched_cfg_equals_separate_passes():
    p = _planner()
    x, k, z = torch.randn(3, 4, 4), torch.tensor([0, 2, 4]), torch.randn(3, 8)
    with torch.no_grad():
        want = cfg_combine(p.model(x, k, z), p.model(x, k, z, torch.zeros(3)), 1.5)
        got = p.denoiser(z)(x, k)
    assert torch.allclose(got, want, atol=1e-5)


def test_plans_start_at_the_current_state_and_actions_are_in_the_box():
    p = _planner()
    obs = np.array([[0.2, -0.4], [1.0, 0.5]], dtype=np.float32)
    plans, scores = p.plan(obs, torch.randn(2, 8), torch.Generator().manual_seed(0))
    assert plans.shape == (2, 3, 4, 4) and scores.shape == (2, 3)
    s0 = p.norms.obs.unnormalize(plans[:, :, 0, :2].numpy())
    assert np.allclose(s0, obs[:, None, :], atol=1e-6)
    a = p.act(obs, torch.randn(2, 8), torch.Generator().manual_seed(0))
    assert a.shape == (2, 2) and np.all(np.abs(a) <= 1)


def test_udiffuser_ignores_the_context():
    p = _planner(conditional=False)
    obs = np.zeros((2, 2), dtype=np.float32)
    a1 = p.act(obs, torch.randn(2, 8), torch.Generator().manual_seed(0))
    a2 = p.act(obs, 100 * torch.randn(2, 8), torch.Generator().manual_seed(0))
    assert np.array_equal(a1, a2) and p.guide is None


def test_warm_start_timesteps_and_level():
    from metadiffuser.diffusion.solvers import SolverOptions, timesteps

    d = GaussianDiffusion(20)
    assert timesteps(d, SolverOptions("ddpm"), k_start=5) == [5, 4, 3, 2, 1, 0]
    ks = timesteps(d, SolverOptions("ddim", sample_steps=10), k_start=9)
    assert ks[0] == 9 and ks[-1] == 0 and len(ks) == 5  # half the grid lies below level 9
    p = _planner(replan_from=0.6)
    assert p.warm_level() == 2  # round(0.6 * 5) - 1
    assert _planner().warm_level() is None


def test_warm_start_shifts_the_previous_plan_and_keeps_the_state_pinned():
    p = _planner(replan_from=0.4)
    prev = torch.arange(2 * 4 * 4, dtype=torch.float32).reshape(2, 4, 4)
    x, k = p.warm_init(prev, torch.Generator().manual_seed(0))
    ab = p.diffusion.alpha_bar[k]
    shifted = torch.cat([prev[:, 1:], prev[:, -1:]], dim=1)
    noise = torch.randn(prev.shape, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(x, ab.sqrt() * shifted + (1 - ab).sqrt() * noise)
    obs = np.array([[0.2, -0.4], [1.0, 0.5]], dtype=np.float32)
    plans, _ = p.plan(obs, torch.randn(2, 8), torch.Generator().manual_seed(0), previous=prev)
    assert np.allclose(p.norms.obs.unnormalize(plans[:, :, 0, :2].numpy()), obs[:, None, :], atol=1e-6)


def test_replanning_policy_feeds_back_the_executed_plan():
    from metadiffuser.planning.planner import ReplanningPolicy

    p = _planner(replan_from=0.4)
    seen = []
    original = p.plan

    def spy(obs, z, generator=None, previous=None):
        seen.append(None if previous is None else previous.clone())
        return original(obs, z, generator, previous)

    p.plan = spy
    pol = ReplanningPolicy(p, torch.randn(3, 8), torch.Generator().manual_seed(0))
    obs = np.zeros((3, 2), dtype=np.float32)
    pol(obs, np.arange(3))
    first = pol.plans.clone()
    pol(obs[[0, 2]], np.array([0, 2]))  # env 1 has ended
    assert seen[0] is None and torch.equal(seen[1], first[[0, 2]])
    assert torch.equal(pol.plans[1], first[1])


def test_bench_settings_parse_and_table():
    import pytest

    from metadiffuser.commands.bench import bench_table, parse_setting

    assert parse_setting("ddpm") == {"solver": "ddpm", "sample_steps": None, "replan_from": 0.0}
    assert parse_setting("dpm++2m:5:warm0.5") == {"solver": "dpm++2m", "sample_steps": 5, "replan_from": 0.5}
    assert parse_setting("ddim:10:noguide")["guide_scale"] == 0.0
    with pytest.raises(ValueError, match="unknown solver"):
        parse_setting("euler:5")
    rows = [
        {"setting": s, "network_calls": c, "mean_return": r, "std_return": 0.1, "fraction_of_oracle": f, "ms_per_step": ms, "network_ms_per_step": ms / 2, "overhead": 1.0}
        for s, c, r, f, ms in (("ddpm", 20, -4.0, 0.9, 100.0), ("ddim:5", 5, -4.2, 0.85, 25.0))
    ]
    table = bench_table(rows, "ddpm")
    assert "| ddim:5 | 5 |" in table and "4.0x" in table and "0.944" in table


def test_cvae_planner_learns_plans_and_keeps_the_state():
    import dataclasses

    from metadiffuser.baselines.cvae import CVAEPlanner, PlanCVAE, train_cvae
    from metadiffuser.data.prepare import Ragged
    from metadiffuser.presets import make_config

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    # two tasks whose plans differ by the sign of the actions; z tells them apart
    base = rng.standard_normal((50, 4, 4)).astype(np.float32)
    plans = [base.copy(), base.copy()]
    plans[0][..., 2:], plans[1][..., 2:] = 1.0, -1.0
    z_bank = torch.stack([torch.full((4, 8), -1.0), torch.full((4, 8), 1.0)])
    d = dataclasses.replace(make_config("point-robot", "quick").diffusion, horizon=4, steps=400, batch_size=64, lr=3e-3, generator="cvae", cvae_hidden=64)
    model = train_cvae(d, Ragged.from_list(plans), z_bank, 2, 2, TrainRuntime(torch.Generator().manual_seed(0), torch.device("cpu"), progress=False))
    assert isinstance(model, PlanCVAE)
    p = _planner()
    cp = CVAEPlanner(model, p.norms, p.context, p.cfg, 2, 2)
    obs = np.array([[0.2, -0.4], [1.0, 0.5]], dtype=np.float32)
    for task, sign in ((0, 1.0), (1, -1.0)):
        x, scores = cp.plan(obs, z_bank[task, :2], torch.Generator().manual_seed(1))
        assert x.shape == (2, 3, 4, 4) and scores.shape == (2, 3)
        assert np.allclose(p.norms.obs.unnormalize(x[:, :, 0, :2].numpy()), obs[:, None], atol=1e-6)  # s_0 pinned
        assert (x[..., 2:] * sign).mean() > 0.8  # the context picks the task's actions


def test_no_cfg_when_the_null_context_was_never_trained():
    """beta = 0 leaves the unconditional branch untrained: omega must not mix it in."""
    p = _planner()
    p0 = Planner(p.model, p.diffusion, p.norms, p.context, p.cfg, 2, 2, conditional=True, uncond_trained=False)
    x, k, z = torch.randn(3, 4, 4), torch.tensor([0, 2, 4]), torch.randn(3, 8)
    with torch.no_grad():
        assert torch.allclose(p0.denoiser(z)(x, k), p.model(x, k, z))
        assert not torch.allclose(p.denoiser(z)(x, k), p.model(x, k, z))
    assert p0.with_config(p.cfg).uncond_trained is False


def test_the_mean_rule_executes_the_mean_first_action_and_keeps_the_best_plan():
    """planner.execute = "mean": the executed action is the mean over candidates of each first action
    (in env units, clipped), the plan kept for warm starts is still the best-scored one, and with one
    candidate both rules act alike."""
    best, mean = _planner(), _planner(execute="mean")
    obs = np.array([[0.2, -0.4], [1.0, 0.5]], dtype=np.float32)
    z = torch.randn(2, 8)
    plans, scores = best.plan(obs, z, torch.Generator().manual_seed(0))
    a_best, kept_best = best.act_and_plan(obs, z, torch.Generator().manual_seed(0))
    a_mean, kept_mean = mean.act_and_plan(obs, z, torch.Generator().manual_seed(0))
    want_best = plans[torch.arange(2), scores.argmax(1), 0, 2:].numpy()
    want_mean = plans[:, :, 0, 2:].mean(1).numpy()
    assert np.allclose(a_best, np.clip(best.norms.act.unnormalize(want_best), -1, 1))
    assert np.allclose(a_mean, np.clip(best.norms.act.unnormalize(want_mean), -1, 1))
    assert not np.allclose(a_best, a_mean)
    assert torch.equal(kept_best, kept_mean)
    one_best, one_mean = _planner(n_candidates=1), _planner(n_candidates=1, execute="mean")
    assert np.allclose(one_best.act(obs, z, torch.Generator().manual_seed(1)), one_mean.act(obs, z, torch.Generator().manual_seed(1)))


def test_an_added_field_at_its_neutral_value_keeps_the_config_hash():
    """planner.execute came after config hashes were published: at "best" it is left out of the hash,
    so every published hash (and the records --carry matches) stays; "mean" is another config."""
    import hashlib
    import json

    from metadiffuser.config import RUNTIME_KEYS, Config, with_overrides
    from metadiffuser.provenance import config_hash

    cfg = Config()
    before = {k: v for k, v in cfg.to_json().items() if k not in RUNTIME_KEYS}
    del before["planner"]["execute"]
    assert config_hash(cfg) == hashlib.sha256(json.dumps(before, sort_keys=True).encode()).hexdigest()[:16]
    assert config_hash(with_overrides(cfg, {"planner.execute": "mean"})) != config_hash(cfg)
