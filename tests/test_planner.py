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
