"""The diffusion maths against closed forms."""

import math

import pytest
import torch

from metadiffuser.diffusion.process import GaussianDiffusion, pin
from metadiffuser.diffusion.schedule import cosine_alpha_bar, cosine_betas, linear_betas, make_betas
from metadiffuser.diffusion.solvers import LOWER_ORDER_FINAL_BELOW, SolverOptions, dpm_solver_2m_step, sample, timesteps


def test_cosine_schedule_matches_closed_form():
    K = 20
    ab = torch.cumprod(1 - cosine_betas(K), 0)
    s = 0.008
    f = lambda t: math.cos((t / K + s) / (1 + s) * math.pi / 2) ** 2  # noqa: E731
    for k in range(K - 1):  # the last beta is clipped at 0.999
        assert ab[k].item() == pytest.approx(f(k + 1) / f(0), rel=1e-9)
    assert cosine_alpha_bar(torch.tensor(0.0)).item() == pytest.approx(1.0)


def test_linear_schedule_endpoints_and_errors():
    b = linear_betas(1000)
    assert b[0].item() == pytest.approx(1e-4) and b[-1].item() == pytest.approx(2e-2)
    with pytest.raises(ValueError, match="unknown noise schedule"):
        make_betas("quadratic", 10)
    with pytest.raises(ValueError, match=">= 1"):
        make_betas("cosine", 0)


def test_q_sample_moments():
    d = GaussianDiffusion(10)
    x0 = torch.full((200_000, 1, 1), 2.0)
    k = torch.full((200_000,), 4, dtype=torch.long)
    xk = d.q_sample(x0, k, torch.randn(x0.shape, generator=torch.Generator().manual_seed(0)))
    ab = d.alpha_bar[4].item()
    assert xk.mean().item() == pytest.approx(2.0 * math.sqrt(ab), abs=0.01)
    assert xk.var().item() == pytest.approx(1 - ab, rel=0.02)


def test_posterior_matches_bayes_rule():
    """q(x_{k-1} | x_k, x_0) from the product of the two Gaussians, computed by hand."""
    d = GaussianDiffusion(8, "linear")
    x0, xk = torch.tensor([[[0.7]]]), torch.tensor([[[-0.3]]])
    for k in range(1, 8):
        kt = torch.tensor([k])
        ab_prev = d.alpha_bar[k - 1].item()
        a, b = d.alphas[k].item(), d.betas[k].item()
        # prior x_{k-1} ~ N(sqrt(ab_prev) x0, 1 - ab_prev); likelihood x_k | x_{k-1} ~ N(sqrt(a) x_{k-1}, b)
        prec = 1 / (1 - ab_prev) + a / b
        mean = (math.sqrt(ab_prev) * 0.7 / (1 - ab_prev) + math.sqrt(a) * -0.3 / b) / prec
        m, v = d.posterior(x0, xk, kt)
        assert m.item() == pytest.approx(mean, rel=1e-4)
        assert v.item() == pytest.approx(1 / prec, rel=1e-4)
    m0, v0 = d.posterior(x0, xk, torch.tensor([0]))
    assert m0.item() == pytest.approx(0.7, abs=1e-6) and v0.item() == pytest.approx(0.0, abs=1e-12)


def test_eps_and_x0_conversions_invert_q_sample():
    d = GaussianDiffusion(20)
    g = torch.Generator().manual_seed(1)
    x0, eps = torch.randn(5, 4, 3, generator=g), torch.randn(5, 4, 3, generator=g)
    k = torch.tensor([0, 3, 7, 12, 19])
    xk = d.q_sample(x0, k, eps)
    assert torch.allclose(d.x0_from_eps(xk, k, eps), x0, atol=1e-4)
    assert torch.allclose(d.eps_from_x0(xk, k, x0), eps, atol=1e-3)
    for pe in (False, True):
        dd = GaussianDiffusion(20, predict_epsilon=pe)
        out = eps if pe else x0
        x0h, epsh = dd.split(out, xk, k)
        assert torch.allclose(x0h, x0, atol=1e-4) and torch.allclose(epsh, eps, atol=1e-3)


def test_ddim_timesteps():
    d = GaussianDiffusion(20)
    assert timesteps(d, SolverOptions("ddpm")) == list(range(19, -1, -1))
    ks = timesteps(d, SolverOptions("ddim", sample_steps=10))
    assert len(ks) == 10 and ks[0] == 19 and ks[-1] == 0 and ks == sorted(ks, reverse=True)


@pytest.mark.parametrize("solver", ["ddpm", "ddim", "dpm++2m"])
def test_perfect_denoiser_recovers_the_data_point(solver):
    """With a model that always predicts the true x0, both solvers must return it."""
    target = torch.tensor([[[1.0, -2.0], [0.5, 0.25]]])
    d = GaussianDiffusion(10)
    out = sample(lambda x, k: target.expand_as(x), d, torch.zeros(3, 2, 2), torch.zeros(2, 2), SolverOptions(solver, sample_steps=5))
    assert torch.allclose(out, target.expand(3, 2, 2), atol=1e-5)


def _gaussian_denoiser(d: GaussianDiffusion, mu: float, s: float):
    """The exact E[x0 | x_k] when x0 ~ N(mu, s^2): the ideal x0-predicting model."""

    def fn(x, k):
        ab = d.alpha_bar[k].reshape(-1, *([1] * (x.dim() - 1)))
        return mu + ab.sqrt() * s**2 / (ab * s**2 + 1 - ab) * (x - ab.sqrt() * mu)

    return fn


def test_deterministic_solvers_follow_the_probability_flow_ode():
    """For Gaussian data the ODE from x_K to x_0 is linear and known; DDIM (eta 0) and
    DPM-Solver++(2M) must approach it as steps grow, and DPM-Solver++ faster."""
    mu, s = 0.7, 0.3
    d = GaussianDiffusion(100, "linear")
    abK = d.alpha_bar[-1]
    xK = torch.linspace(-2.5, 2.5, 11).reshape(11, 1, 1)
    exact = mu + s / (abK * s**2 + 1 - abK).sqrt() * (xK - abK.sqrt() * mu)
    fn = _gaussian_denoiser(d, mu, s)
    err = {}
    for solver in ("ddim", "dpm++2m"):
        for n in (5, 10, 50):
            out = sample(fn, d, torch.zeros_like(xK), torch.zeros(1, 1), SolverOptions(solver, sample_steps=n), x_init=xK)
            err[solver, n] = float((out - exact).abs().max())
    for solver in ("ddim", "dpm++2m"):
        assert err[solver, 50] < err[solver, 10] < err[solver, 5]
    assert err["dpm++2m", 10] < 0.5 * err["ddim", 10]
    assert err["dpm++2m", 10] < 0.05  # (0.040 measured; DDIM-10: 0.27)


def test_dpm_solver_first_order_step_is_ddims_and_lower_order_final_takes_it_last():
    """DPM-Solver++'s first-order step is DDIM's (eta 0) in closed form; `lower_order_final` takes it for the
    last step of chains shorter than LOWER_ORDER_FINAL_BELOW steps, and changes nothing in longer ones."""
    d = GaussianDiffusion(100, "cosine")
    x, x0 = torch.randn(5, 3, 2), torch.randn(5, 3, 2)
    for k, kn in ((99, 60), (40, 10), (10, 0)):
        ab_t, ab_n = d.alpha_bar[k], d.alpha_bar[kn]
        eps = (x - ab_t.sqrt() * x0) / (1 - ab_t).sqrt()
        step, _ = dpm_solver_2m_step(x, x0, None, None, ab_t, ab_n)
        assert torch.allclose(step, ab_n.sqrt() * x0 + (1 - ab_n).sqrt() * eps, atol=1e-5)
    fn = _gaussian_denoiser(d, 0.7, 0.3)
    xK = torch.linspace(-2.5, 2.5, 11).reshape(11, 1, 1)

    def run(solver, n, lof=False):
        return sample(fn, d, torch.zeros_like(xK), torch.zeros(1, 1), SolverOptions(solver, sample_steps=n, lower_order_final=lof), x_init=xK)

    assert torch.allclose(run("dpm++2m", 3, lof=True), run("ddim", 3), atol=1e-6)  # both steps first-order
    assert not torch.allclose(run("dpm++2m", 3), run("ddim", 3), atol=1e-4)
    assert not torch.allclose(run("dpm++2m", 10, lof=True), run("dpm++2m", 10), atol=1e-4)
    assert torch.equal(run("dpm++2m", LOWER_ORDER_FINAL_BELOW, lof=True), run("dpm++2m", LOWER_ORDER_FINAL_BELOW))


def test_ddim_eta_one_matches_ddpm_posterior_variance():
    """DDIM's sigma at eta = 1 over consecutive steps is the DDPM posterior std."""
    d = GaussianDiffusion(20)
    k, kn = 10, 9
    ab, abn = d.alpha_bar[k], d.alpha_bar[kn]
    sigma = ((1 - abn) / (1 - ab) * (1 - ab / abn)).sqrt()
    assert torch.allclose(sigma**2, d.post_var[k], rtol=1e-5)


def test_pin_overwrites_only_masked_entries():
    x, v = torch.zeros(2, 3, 2), torch.ones(2, 3, 2)
    m = torch.zeros(3, 2)
    m[0, 0] = 1
    y = pin(x, v, m)
    assert y[:, 0, 0].eq(1).all() and y.sum() == 2
