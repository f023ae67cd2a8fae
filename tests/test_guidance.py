"""Classifier-free combination, the sign of each guide, and state pinning in the sampler."""

import pytest
import torch

from metadiffuser.context.models import DynamicsModel, RewardModel
from metadiffuser.diffusion.guidance import DynamicsGuide, RewardGuide, cfg_combine, dual_guide
from metadiffuser.diffusion.process import GaussianDiffusion
from metadiffuser.diffusion.solvers import SolverOptions, sample

OBS, ACT, Z = 2, 2, 3


def test_cfg_combination():
    c, u = torch.tensor([2.0, -1.0]), torch.tensor([1.0, 1.0])
    assert torch.equal(cfg_combine(c, u, 1.0), c)
    assert torch.equal(cfg_combine(c, u, 0.0), u)
    assert torch.allclose(cfg_combine(c, u, 1.5), torch.tensor([2.5, -2.0]))  # u + 1.5 (c - u)


def _models():
    torch.manual_seed(0)
    return RewardModel(OBS, ACT, Z, hidden=16, layers=2), DynamicsModel(OBS, ACT, Z, hidden=16, layers=2)


def test_reward_guide_step_raises_J():
    R, _ = _models()
    g = RewardGuide(R, OBS)
    x, z = torch.randn(8, 4, OBS + ACT), torch.randn(8, Z)
    d = g.gradient(x, z, torch.zeros(8, dtype=torch.long))
    assert (g.objective(x + 1e-2 * d, z) > g.objective(x, z)).all()


def test_dynamics_guide_step_lowers_zeta():
    _, P = _models()
    g = DynamicsGuide(P, OBS)
    x, z = torch.randn(8, 4, OBS + ACT), torch.randn(8, Z)
    d = g.gradient(x, z, torch.zeros(8, dtype=torch.long))
    assert (g.objective(x + 1e-2 * d, z) < g.objective(x, z)).all()


def test_dual_guide_is_grad_J_minus_lambda_grad_zeta():
    R, P = _models()
    x, z, k = torch.randn(4, 4, OBS + ACT), torch.randn(4, Z), torch.zeros(4, dtype=torch.long)
    gj = RewardGuide(R, OBS).gradient(x, z, k)
    gz = DynamicsGuide(P, OBS).gradient(x, z, k)  # already -grad zeta
    assert torch.allclose(dual_guide(R, P, OBS, 0.5).gradient(x, z, k), gj + 0.5 * gz, atol=1e-6)


class _ToyReward(torch.nn.Module):
    """R = -(a - 0.8)^2 summed over action dims: J peaks at a = 0.8."""

    def forward(self, s, a, z):
        return -(a - 0.8).pow(2).sum(-1)


@pytest.mark.parametrize("predict_epsilon,space", [(False, "eps"), (True, "eps"), (False, "x0"), (True, "x0")])
def test_guided_sampling_raises_return_and_keeps_pinned_state(predict_epsilon, space):
    d = GaussianDiffusion(20, predict_epsilon=predict_epsilon)
    guide = RewardGuide(_ToyReward(), OBS)
    cond = torch.zeros(64, 4, OBS + ACT)
    cond[:, 0, :OBS] = torch.tensor([0.3, -0.7])
    mask = torch.zeros(4, OBS + ACT)
    mask[0, :OBS] = 1

    def model(x, k):  # a denoiser whose data distribution is N(0, I): predicts x0 = 0 / eps = x_k-scaled
        return d.eps_from_x0(x, k, torch.zeros_like(x)) if predict_epsilon else torch.zeros_like(x)

    z = torch.zeros(64, Z)
    outs = {}
    strong = 2.0 if space == "eps" else 0.2  # x0-space steps are not damped by (1 - alpha_bar)
    for scale in (0.0, strong):
        g = torch.Generator().manual_seed(0)
        x = sample(model, d, cond, mask, SolverOptions("ddpm", guide_scale=scale, t_stopgrad=0, guide_space=space), guide, z, g)
        assert torch.equal(x[:, 0, :OBS], cond[:, 0, :OBS])  # state pinned exactly
        outs[scale] = guide.objective(x, z).mean().item()
    assert outs[strong] > outs[0.0] + 0.1
