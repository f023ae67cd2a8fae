"""Classifier-free combination, the sign of each guide, and state pinning in the sampler."""

import pytest
import torch

from metadiffuser.config import PlannerConfig
from metadiffuser.context.models import DynamicsModel, RewardModel
from metadiffuser.diffusion.guidance import DynamicsGuide, RewardGuide, WindowReturnGuide, cfg_combine, dual_guide
from metadiffuser.diffusion.process import GaussianDiffusion
from metadiffuser.diffusion.solvers import GUIDE_MAX_X0_GAIN, SolverOptions, guided_eps, sample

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


def test_dual_guide_with_a_window_return_model():
    """reward_arch unet: J is the window model's output; the dynamics part is unchanged."""
    from metadiffuser.context.window_reward import WindowReturnModel

    R, P = _models()
    torch.manual_seed(1)
    W = WindowReturnModel(4, OBS + ACT, Z, dim=8, dim_mults=(1, 2))
    x, z, k = torch.randn(4, 4, OBS + ACT), torch.randn(4, Z), torch.zeros(4, dtype=torch.long)
    xr = x.clone().requires_grad_(True)
    (gw,) = torch.autograd.grad(W(xr, z).sum(), xr)
    assert torch.allclose(WindowReturnGuide(W).gradient(x, z, k), gw, atol=1e-6)
    gz = DynamicsGuide(P, OBS).gradient(x, z, k)
    assert torch.allclose(dual_guide(R, P, OBS, 0.5, window_return=W).gradient(x, z, k), gw + 0.5 * gz, atol=1e-6)
    d = WindowReturnGuide(W).gradient(x, z, k)
    assert (W(x + 1e-2 * d, z) > W(x, z)).all()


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

    def model(x, k):
        """The exact denoiser of data x0 ~ N(0, I): E[x0 | x_k] = sqrt(alpha_bar_k) x_k. It reads its
        input, as a trained model must for a guide's shift to carry over to the next step (a model
        that ignored it, e.g. x0_hat = 0, would undo every shift, and with t_stopgrad > 0 return an
        unguided plan)."""
        ab = d.alpha_bar[k].reshape(-1, 1, 1)
        x0 = ab.sqrt() * x
        return d.eps_from_x0(x, k, x0) if predict_epsilon else x0

    z = torch.zeros(64, Z)
    outs, a0 = {}, {}
    strong = 2.0 if space == "eps" else 0.2  # x0-space steps are not damped by (1 - alpha_bar)
    t_stopgrad = PlannerConfig().t_stopgrad  # the default: no guide in the last steps
    assert t_stopgrad > 0
    for scale in (0.0, strong):
        g = torch.Generator().manual_seed(0)
        x = sample(model, d, cond, mask, SolverOptions("ddpm", guide_scale=scale, t_stopgrad=t_stopgrad, guide_space=space), guide, z, g)
        assert torch.equal(x[:, 0, :OBS], cond[:, 0, :OBS])  # state pinned exactly
        outs[scale], a0[scale] = guide.objective(x, z).mean().item(), x[:, 0, OBS:]
    assert outs[strong] > outs[0.0] + 0.1
    assert (a0[strong] - 0.8).abs().mean() < (a0[0.0] - 0.8).abs().mean() - 0.05  # the executed action moves to J's peak


def test_the_eps_guide_is_eq_8_at_low_noise_and_bounded_at_the_top():
    """x0 moves by scale * (1 - ab) / sqrt(ab) * g under eq. 8; capped at scale * g where that gain
    exceeds 1 (the top steps, ab -> 0), exact below."""
    d = GaussianDiffusion(20)  # cosine
    x, eps, g = torch.randn(3, 4, 4), torch.randn(3, 4, 4), torch.randn(3, 4, 4)
    scale = 0.7
    for k in (19, 15, 10, 5, 0):
        kt = torch.full((3,), k, dtype=torch.long)
        ab = d.alpha_bar[k]
        shift = d.x0_from_eps(x, kt, guided_eps(eps, g, ab, scale)) - d.x0_from_eps(x, kt, eps)
        gain = float((1 - ab) / ab.sqrt())
        assert torch.allclose(shift, scale * min(gain, GUIDE_MAX_X0_GAIN) * g, atol=1e-4 * max(gain, 1)), k
        if gain <= 1:  # eq. 8 itself
            assert torch.allclose(guided_eps(eps, g, ab, scale), eps - scale * (1 - ab).sqrt() * g)
    assert float((1 - d.alpha_bar[19]) / d.alpha_bar[19].sqrt()) > 100  # the top step: eq. 8 would push x0 by > 100 x scale x g
