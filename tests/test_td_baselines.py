"""The TD baselines (FOCAL, CORRO): FOCAL's distance metric loss against its closed form, the KL
the value penalty uses, the penalty = alpha x divergence in the critic target, a two-task bandit
where the conditioned agent beats the same agent with z zeroed, FOCAL's encoder learning to tell
tasks apart, and quick-preset runs of both agents end to end."""

import json
import math

import numpy as np
import pytest
import torch

from metadiffuser.baselines.brac import Brac, TanhGaussianPolicy, Transitions, gaussian_kl, train_brac
from metadiffuser.cli import main
from metadiffuser.config import TDConfig
from metadiffuser.context.focal import FocalEncoder, distance_metric_loss
from metadiffuser.context.pretrain import METRIC, pretrain_context
from metadiffuser.data.prepare import Ragged
from metadiffuser.resume import TrainRuntime


@pytest.mark.parametrize("power", [2.0, 1.0])
def test_distance_metric_loss_closed_form(power):
    z = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]], requires_grad=True)
    tasks = torch.tensor([0, 0, 1])
    beta, eps = 2.0, 0.1
    out = distance_metric_loss(z, tasks, beta=beta, power=power, eps=eps)
    # pairs: (0,1) same task, squared distance 1; (0,2) and (1,2) different, distances 2 and sqrt(5)
    neg = (beta / (2.0**power + eps) + beta / (math.sqrt(5.0) ** power + eps)) / 2
    assert out["dml_pos"].item() == pytest.approx(1.0)
    assert out["dml_neg"].item() == pytest.approx(neg, rel=1e-6)
    assert out["dml"].item() == pytest.approx(1.0 + neg, rel=1e-6)
    out["dml"].backward()
    assert torch.isfinite(z.grad).all()
    # identical embeddings of different tasks: bounded by beta / eps, finite gradient
    same = torch.zeros(2, 2, requires_grad=True)
    out = distance_metric_loss(same, torch.tensor([0, 1]), beta=beta, power=power, eps=eps)
    assert out["dml"].item() == pytest.approx(beta / eps, rel=1e-4) and out["dml_pos"].item() == 0.0
    out["dml"].backward()
    assert torch.isfinite(same.grad).all()
    with pytest.raises(ValueError, match=r"z \[B, z_dim\] and tasks \[B\]"):
        distance_metric_loss(torch.zeros(3, 2), torch.zeros(2))


def test_gaussian_kl_and_its_invariance_under_tanh():
    g = torch.Generator().manual_seed(0)
    mp, lp, mq, lq = (torch.randn(5, 3, generator=g) * 0.5 for _ in range(4))
    ref = torch.distributions.kl_divergence(torch.distributions.Normal(mp, lp.exp()), torch.distributions.Normal(mq, lq.exp())).sum(-1)
    assert torch.allclose(gaussian_kl(mp, lp, mq, lq), ref, atol=1e-5)
    # D of two tanh-Gaussian policies = E_{a ~ pi}[log pi(a) - log pi_b(a)] with tanh's Jacobian (Monte Carlo)
    torch.manual_seed(0)
    pi, pib = TanhGaussianPolicy(2, 2, 1, 16, 1), TanhGaussianPolicy(2, 2, 1, 16, 1)
    s, z = torch.randn(1, 2, generator=g) * 0.3, torch.zeros(1, 1)
    with torch.no_grad():
        (m1, l1), (m2, l2) = pi(s, z), pib(s, z)
        u = m1 + l1.exp() * torch.randn(200_000, 2, generator=g)
        a = torch.tanh(u)
        mc = (pi.log_prob(s.expand(len(a), -1), z.expand(len(a), -1), a) - pib.log_prob(s.expand(len(a), -1), z.expand(len(a), -1), a)).mean()
        assert mc.item() == pytest.approx(gaussian_kl(m1, l1, m2, l2).item(), abs=0.02)


def _brac(alpha: float, seed: int = 0) -> Brac:
    torch.manual_seed(seed)
    return Brac(3, 2, 4, TDConfig(hidden=16, layers=1, alpha=alpha, discount=0.9, reward_scale=2.0))


def test_value_penalty_is_alpha_times_the_divergence():
    g = torch.Generator().manual_seed(1)
    s2, z = torch.randn(8, 3, generator=g), torch.randn(8, 4, generator=g)
    r, done = torch.randn(8, generator=g), torch.tensor([0.0, 1.0] * 4)
    with_penalty, without = _brac(alpha=0.7), _brac(alpha=0.0)
    y_pen, div = with_penalty.critic_target(r, s2, done, z, torch.Generator().manual_seed(5))
    y_free, _ = without.critic_target(r, s2, done, z, torch.Generator().manual_seed(5))
    assert (div > 0).all()
    assert torch.allclose(y_free - y_pen, 0.9 * (1 - done) * 0.7 * div, atol=1e-6)
    # the target pays the reward (scaled) and nothing of the future at a termination
    q_next = torch.min(*(q(s2, without.policy.rsample(s2, z, torch.Generator().manual_seed(5)), z) for q in (without.q1_target, without.q2_target)))
    assert torch.allclose(y_free, 2.0 * r + 0.9 * (1 - done) * q_next, atol=1e-6)
    # the actor loss is alpha x D minus the critics' minimum, and its D is the same divergence
    loss, d = with_penalty.actor_loss(s2, z, torch.Generator().manual_seed(7))
    assert torch.allclose(d, with_penalty.divergence(s2, z))
    a = with_penalty.policy.rsample(s2, z, torch.Generator().manual_seed(7))
    q = torch.min(with_penalty.q1(s2, a, z), with_penalty.q2(s2, a, z))
    assert loss.item() == pytest.approx((0.7 * d - q).mean().item(), rel=1e-5)


def test_behavior_fit_recovers_a_gaussian_and_starts_the_actor():
    """Actions tanh(u), u ~ N(0.5 + 0.5 s, 0.2^2): the beta-NLL fit finds the mean and the spread;
    with no TD steps the actor is the fitted behaviour policy (behaviour cloning)."""
    g = torch.Generator().manual_seed(0)
    s = torch.rand(2048, 1, generator=g) * 2 - 1
    act = torch.tanh(0.5 + 0.5 * s + 0.2 * torch.randn(2048, 1, generator=g))
    data = Transitions(obs=s, act=act, rew=torch.zeros(2048), next_obs=s, done=torch.ones(2048), task=torch.zeros(2048, dtype=torch.long))
    cfg = TDConfig(hidden=32, layers=2, batch_size=256, behavior_steps=600, steps=0, lr=3e-3)
    torch.manual_seed(0)
    rt = TrainRuntime(torch.Generator().manual_seed(1), torch.device("cpu"), progress=False)
    model = train_brac(cfg, data, torch.zeros(1, 1, 2), Brac(1, 1, 2, cfg), rt)
    probe = torch.tensor([[-0.5], [0.0], [0.5]])
    with torch.no_grad():
        mean, log_std = model.behavior(probe, torch.zeros(3, 2))
    assert torch.allclose(mean[:, 0], 0.5 + 0.5 * probe[:, 0], atol=0.06), mean
    assert torch.allclose(log_std.exp()[:, 0], torch.full((3,), 0.2), atol=0.04), log_std.exp()
    assert all(torch.equal(p, q) for p, q in zip(model.policy.parameters(), model.behavior.parameters()))


def _bandit(n: int = 512) -> Transitions:
    """Two one-step tasks, reward -(a - g)^2 with g = +0.6 / -0.6; actions uniform (broad data)."""
    g = torch.Generator().manual_seed(0)
    task = torch.arange(n) % 2
    act = torch.rand(n, 1, generator=g) * 2 - 1
    goal = torch.where(task == 0, 0.6, -0.6)
    zeros = torch.zeros(n, 1)
    return Transitions(obs=zeros, act=act, rew=-(act[:, 0] - goal).pow(2), next_obs=zeros, done=torch.ones(n), task=task)


def _train_bandit(z_bank: torch.Tensor) -> TanhGaussianPolicy:
    cfg = TDConfig(hidden=32, layers=2, batch_size=64, behavior_steps=50, steps=200, lr=3e-3, alpha=0.01, z_bank=1)
    torch.manual_seed(0)
    rt = TrainRuntime(torch.Generator().manual_seed(1), torch.device("cpu"), progress=False)
    return train_brac(cfg, _bandit(), z_bank, Brac(1, 1, 2, cfg), rt).policy


def test_the_conditioned_agent_beats_the_same_agent_with_z_zeroed():
    onehot = torch.eye(2)[:, None]  # [2 tasks, 1, 2]
    s = torch.zeros(2, 1)

    def bandit_return(policy, z):
        a = policy.act(s, z)[:, 0]
        return -((a - torch.tensor([0.6, -0.6])) ** 2).mean().item()

    conditioned = bandit_return(_train_bandit(onehot), onehot[:, 0])
    blind = bandit_return(_train_bandit(torch.zeros_like(onehot)), torch.zeros(2, 2))
    assert conditioned > -0.05, conditioned  # near each task's best action
    assert blind < -0.25, blind  # one action for both tasks: at best 0.36 away on average
    rt = TrainRuntime(torch.Generator(), torch.device("cpu"), progress=False)
    with pytest.raises(ValueError, match="z bank"):  # two tasks in the data, one in the bank
        train_brac(TDConfig(steps=1, behavior_steps=0), _bandit(8), torch.zeros(1, 1, 2), Brac(1, 1, 2, TDConfig(hidden=8, layers=1)), rt)


def test_transitions_reject_nan_and_mismatched_rows():
    t = _bandit(8)
    with pytest.raises(ValueError, match="rew holds NaN"):
        Transitions(t.obs, t.act, t.rew * float("nan"), t.next_obs, t.done, t.task)
    with pytest.raises(ValueError, match="done has 7 rows, obs has 8"):
        Transitions(t.obs, t.act, t.rew, t.next_obs, t.done[:7], t.task)


def test_focal_metric_training_separates_reward_tasks(reward_shift_tasks, train_on_reward_shift_tasks):
    """Tasks with the same dynamics and reward r = s'_x + c_i: FOCAL's z must tell them apart."""
    trans, wins = reward_shift_tasks
    cfg, _, z = train_on_reward_shift_tasks("focal", FocalEncoder, METRIC)
    rt = TrainRuntime(torch.Generator().manual_seed(1), torch.device("cpu"), progress=False)
    d = torch.cdist(z, z)
    same = torch.stack([d[2 * t, 2 * t + 1] for t in range(4)]).mean()
    other = torch.stack([d[2 * t, 2 * u] for t in range(4) for u in range(4) if t != u]).min()
    assert other > 3 * same, (same, other)
    with pytest.raises(ValueError, match="needs a FocalEncoder"):  # DML on per-transition embeddings
        pretrain_context(cfg, Ragged.from_list(wins), Ragged.from_list(trans), 2, 2, rt, objective=METRIC)


@pytest.mark.parametrize("agent", ["focal", "corro"])
def test_quick_run_end_to_end(tmp_path, capsys, agent):
    out = tmp_path / agent
    assert main(["run", "--preset", "quick", "--agent", agent, "--out", str(out), "--quiet"]) == 0
    for f in (f"seed_0/{agent}_context.safetensors", f"seed_0/{agent}.safetensors", f"seed_0/{agent}.json", "results.json"):
        assert (out / f).exists(), f
    assert not (out / "seed_0" / "context.safetensors").exists()  # the planner's name stays free
    records = json.loads((out / "results.json").read_text())
    assert {r["method"] for r in records} == {agent} and {r["warm_start"] for r in records} == {"expert", "medium", "random"}
    assert all(np.isfinite(r["mean_return"]) for r in records)
    meta = json.loads((out / "seed_0" / f"{agent}_context.json").read_text())
    assert meta["sections"]["context"]["encoder"] == agent  # the agent fixes its encoder
    first = (out / "results.json").read_bytes()
    assert main(["run", "--out", str(out), "--quiet"]) == 0  # resumes: every stage skips
    assert "skipping" in capsys.readouterr().out and (out / "results.json").read_bytes() == first


def test_z_standardisation_is_fitted_on_the_bank_kept_in_the_checkpoint_and_applied_at_meta_test(tmp_path):
    """`td.z_norm` (the default): BRAC reads z standardised by the training z bank's per-dimension statistics, and
    the meta-test policy divides the inferred z by the same ones (read back from the checkpoint)."""
    from safetensors.torch import load_file

    from metadiffuser.config import with_overrides
    from metadiffuser.methods.registry import agent_of
    from metadiffuser.methods.td_agent import z_normalizer
    from metadiffuser.presets import make_config
    from metadiffuser.runs import RunDir, load_config

    bank = torch.randn(3, 5, 4, generator=torch.Generator().manual_seed(0)) * torch.tensor([0.01, 0.1, 1.0, 10.0]) + 2.0
    zn = z_normalizer(bank)
    flat = zn.normalize(bank).reshape(-1, 4)
    assert torch.allclose(flat.mean(0), torch.zeros(4), atol=1e-5) and torch.allclose(flat.std(0, unbiased=False), torch.ones(4), atol=1e-4)
    out = tmp_path / "corro"
    assert main(["run", "--preset", "quick", "--agent", "corro", "--eval.warm_starts", "expert", "--out", str(out), "--quiet"]) == 0  # on by default
    tensors = load_file(out / "seed_0" / "corro.safetensors")
    assert {"z_norm.mean", "z_norm.std"} <= set(tensors)
    cfg = load_config(RunDir(out))
    off = with_overrides(make_config("point-robot", "quick"), {"td.z_norm": False})
    assert cfg.td.z_norm and cfg.section("td")["z_norm"] is True and "z_norm" not in off.section("td")  # runs made before it keep their hash
    agent = agent_of(cfg).load(cfg, RunDir(out), 0, torch.device("cpu"))
    z = torch.randn(2, cfg.context.z_dim)
    want = (z - tensors["z_norm.mean"]) / tensors["z_norm.std"]
    assert torch.allclose(agent.policy_for(z, 3).z, want.repeat_interleave(3, 0))
