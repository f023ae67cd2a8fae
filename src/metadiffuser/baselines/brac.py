"""BRAC with value penalty (Wu, Tucker & Nachum 2019), context-conditioned: the offline actor-critic
of the paper's FOCAL and CORRO baselines.

Every network reads [s, z]: the normalised state and the task's context (fixed here: the encoder
is trained apart and its z is given, so no TD gradient reaches it, as in FOCAL). The pieces:

    behaviour policy  pi_b(a | s, z), tanh-Gaussian, fit by maximum likelihood on the data first
                      (beta-NLL: each sample's NLL weighted by its stop-gradient variance^beta; plain NLL
                      fits the mean badly where the variance can shrink elsewhere: on Point-Robot's expert
                      data its action error stayed at 0.29 of a mean |a| of 0.31, beta = 0.5 reaches 0.06)
    twin critics      Q_1, Q_2 and their Polyak-averaged targets
    actor             pi(a | s, z), tanh-Gaussian, reparameterised (SAC-style), started from pi_b (a
                      random actor's KL to a sharp pi_b is in the thousands, and the penalised targets
                      it feeds the critics take thousands of steps to forget)
    divergence        D(s) = KL(pi(. | s, z) || pi_b(. | s, z))

    critic target     y = r + gamma (1 - done) (min_i Q'_i(s', a') - alpha D(s')),  a' ~ pi(. | s')
    actor loss        alpha D(s) - min_i Q_i(s, a~),  a~ ~ pi(. | s)

Both policies squash the same kind of Gaussian through the same tanh, and KL is invariant under a
shared bijection, so D is the closed-form KL of the two pre-tanh diagonal Gaussians: exact, with
no sampling noise. D contains -H(pi), so no separate entropy term is needed. With `alpha_lr > 0`
alpha follows FOCAL-ICLR's dual update towards `target_divergence`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from metadiffuser.config import TDConfig
from metadiffuser.data.normalizer import Normalizer
from metadiffuser.nn.mlp import MLP
from metadiffuser.resume import TrainRuntime

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
ACTION_EDGE = 1.0 - 1e-3  # data actions at the bounds (a saturated expert) are pulled inside for atanh


class TanhGaussianPolicy(nn.Module):
    """(s, z) -> a diagonal Gaussian over pre-tanh actions u; the action is tanh(u)."""

    def __init__(self, obs_dim: int, act_dim: int, z_dim: int, hidden: int, layers: int):
        super().__init__()
        self.act_dim = act_dim
        self.net = MLP(obs_dim + z_dim, 2 * act_dim, hidden=hidden, layers=layers)

    def forward(self, s: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, log_std) of u, each [..., act_dim]."""
        mean, log_std = self.net(torch.cat([s, z], -1)).chunk(2, -1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def rsample(self, s: torch.Tensor, z: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """A reparameterised action tanh(mean + std * noise)."""
        mean, log_std = self(s, z)
        noise = torch.randn(mean.shape, generator=generator, device=mean.device)
        return torch.tanh(mean + log_std.exp() * noise)

    def log_prob(self, s: torch.Tensor, z: torch.Tensor, a: torch.Tensor, nll_beta: float = 0.0) -> torch.Tensor:
        """log pi(a | s, z) [...] of actions a in (-1, 1), tanh's Jacobian included. With
        `nll_beta` > 0, each dimension's term is weighted by its (stop-gradient) variance^beta
        (beta-NLL, Seitzer et al. 2022): the same maximum, better-conditioned gradients."""
        mean, log_std = self(s, z)
        a = a.clamp(-ACTION_EDGE, ACTION_EDGE)
        u = torch.atanh(a)
        normal = -0.5 * ((u - mean) / log_std.exp()).pow(2) - log_std - 0.5 * math.log(2 * math.pi)
        if nll_beta:
            normal = normal * (2 * nll_beta * log_std).exp().detach()
        return (normal - torch.log1p(-a.pow(2))).sum(-1)

    @torch.no_grad()
    def act(self, s: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The deterministic action tanh(mean) that meta-test executes."""
        return torch.tanh(self(s, z)[0])


def gaussian_kl(mean_p: torch.Tensor, log_std_p: torch.Tensor, mean_q: torch.Tensor, log_std_q: torch.Tensor) -> torch.Tensor:
    """KL(N(mean_p, std_p) || N(mean_q, std_q)) of diagonal Gaussians, summed over the last axis."""
    var_p, var_q = (2 * log_std_p).exp(), (2 * log_std_q).exp()
    return (log_std_q - log_std_p + (var_p + (mean_p - mean_q).pow(2)) / (2 * var_q) - 0.5).sum(-1)


class Critic(nn.Module):
    """Q(s, a, z)."""

    def __init__(self, obs_dim: int, act_dim: int, z_dim: int, hidden: int, layers: int):
        super().__init__()
        self.net = MLP(obs_dim + act_dim + z_dim, 1, hidden=hidden, layers=layers)

    def forward(self, s: torch.Tensor, a: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([s, a, z], -1)).squeeze(-1)


@dataclass
class Transitions:
    """The training tasks' transitions, flat: obs / next_obs normalised, actions in [-1, 1],
    rewards as collected, done = the episode terminated (a time limit is not a termination)."""

    obs: torch.Tensor  # [N, obs_dim]
    act: torch.Tensor  # [N, act_dim]
    rew: torch.Tensor  # [N]
    next_obs: torch.Tensor  # [N, obs_dim]
    done: torch.Tensor  # [N]
    task: torch.Tensor  # [N] index into the z bank

    def __post_init__(self):
        n = len(self.obs)
        for name in ("act", "rew", "next_obs", "done", "task"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"Transitions: {name} has {len(getattr(self, name))} rows, obs has {n}")
        for name in ("obs", "act", "rew", "next_obs"):
            if not torch.isfinite(getattr(self, name)).all():
                raise ValueError(f"Transitions: {name} holds NaN or inf")

    def sample(self, n: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
        idx = torch.randint(0, len(self.obs), (n,), generator=generator)
        return self.obs[idx], self.act[idx], self.rew[idx], self.next_obs[idx], self.done[idx], self.task[idx]


class Brac(nn.Module):
    """The behaviour policy, actor, twin critics and their targets, and alpha (a buffer, so the
    resumable state keeps it)."""

    alpha: torch.Tensor

    def __init__(self, obs_dim: int, act_dim: int, z_dim: int, cfg: TDConfig):
        super().__init__()
        args = (obs_dim, act_dim, z_dim, cfg.hidden, cfg.layers)
        self.behavior, self.policy = TanhGaussianPolicy(*args), TanhGaussianPolicy(*args)
        self.q1, self.q2, self.q1_target, self.q2_target = Critic(*args), Critic(*args), Critic(*args), Critic(*args)
        self.q1_target.load_state_dict(self.q1.state_dict())
        self.q2_target.load_state_dict(self.q2.state_dict())
        for p in (*self.q1_target.parameters(), *self.q2_target.parameters()):
            p.requires_grad_(False)
        self.register_buffer("alpha", torch.tensor(float(cfg.alpha)))
        self.cfg = cfg

    def divergence(self, s: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """D(s) [B] = KL(pi || pi_b); the behaviour policy is fixed here (no gradient to it)."""
        mean, log_std = self.policy(s, z)
        with torch.no_grad():
            mean_b, log_std_b = self.behavior(s, z)
        return gaussian_kl(mean, log_std, mean_b, log_std_b)

    def behavior_loss(self, s: torch.Tensor, a: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return -self.behavior.log_prob(s, z, a, self.cfg.behavior_nll_beta).mean()

    @torch.no_grad()
    def critic_target(self, r, s2, done, z, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(y [B], D(s') [B]): the penalised TD target and the divergence it subtracts."""
        a2 = self.policy.rsample(s2, z, generator)
        q_next = torch.min(self.q1_target(s2, a2, z), self.q2_target(s2, a2, z))
        div = self.divergence(s2, z)
        y = self.cfg.reward_scale * r + self.cfg.discount * (1.0 - done) * (q_next - self.alpha * div)
        return y, div

    def critic_loss(self, s, a, r, s2, done, z, generator: torch.Generator | None = None) -> torch.Tensor:
        y, _ = self.critic_target(r, s2, done, z, generator)
        return (self.q1(s, a, z) - y).pow(2).mean() + (self.q2(s, a, z) - y).pow(2).mean()

    def actor_loss(self, s, z, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(loss, D(s) [B]); the critics get no gradient from it."""
        a = self.policy.rsample(s, z, generator)
        q = torch.min(self.q1(s, a, z), self.q2(s, a, z))
        div = self.divergence(s, z)
        return (self.alpha * div - q).mean(), div

    @torch.no_grad()
    def update_targets(self) -> None:
        for net, target in ((self.q1, self.q1_target), (self.q2, self.q2_target)):
            for p, pt in zip(net.parameters(), target.parameters()):
                pt.lerp_(p, self.cfg.tau)

    @torch.no_grad()
    def update_alpha(self, div: torch.Tensor) -> None:
        """FOCAL-ICLR's dual step: alpha grows while D [B] exceeds the target, shrinks below it
        (on the device: no host sync per step)."""
        if self.cfg.alpha_lr > 0:
            self.alpha.copy_((self.alpha + self.cfg.alpha_lr * (div.mean() - self.cfg.target_divergence)).clamp(0.0, self.cfg.alpha_max))


def train_brac(cfg: TDConfig, data: Transitions, z_bank: torch.Tensor, model: Brac, rt: TrainRuntime) -> Brac:
    """`cfg.behavior_steps` of behaviour cloning, then `cfg.steps` actor-critic steps; each sample's
    z is a random entry of its task's row of `z_bank` [n_tasks, size, z_dim]. Resumable."""
    if z_bank.dim() != 3 or int(data.task.max()) >= len(z_bank):
        raise ValueError(f"z bank [n_tasks, size, z_dim] must cover every task of the data, got {tuple(z_bank.shape)} for task index {int(data.task.max())}")
    generator, device = rt.generator, rt.device
    model = model.to(device).train()
    opts = {
        "behavior_opt": torch.optim.Adam(model.behavior.parameters(), lr=cfg.lr),
        "actor_opt": torch.optim.Adam(model.policy.parameters(), lr=cfg.lr),
        "critic_opt": torch.optim.Adam([*model.q1.parameters(), *model.q2.parameters()], lr=cfg.lr),
    }
    state = rt.state({"brac": model}, opts)

    def batch():
        s, a, r, s2, done, task = data.sample(cfg.batch_size, generator)
        z = z_bank[task, torch.randint(0, z_bank.shape[1], (len(task),), generator=generator)]
        return [t.to(device) for t in (s, a, r, s2, done, z)]

    def step(opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    def step_fn(i: int) -> dict[str, torch.Tensor]:
        s, a, r, s2, done, z = batch()
        if i < cfg.behavior_steps:
            loss = model.behavior_loss(s, a, z)
            step(opts["behavior_opt"], loss)
            if i == cfg.behavior_steps - 1:  # the actor starts as the behaviour policy (steps = 0: BC)
                model.policy.load_state_dict(model.behavior.state_dict())
            return {"behavior_nll": loss.detach()}
        critic = model.critic_loss(s, a, r, s2, done, z, generator)
        step(opts["critic_opt"], critic)
        actor, div = model.actor_loss(s, z, generator)
        step(opts["actor_opt"], actor)
        model.update_targets()
        model.update_alpha(div.detach())
        return {"critic_loss": critic.detach(), "actor_loss": actor.detach(), "divergence": div.mean().detach(), "alpha": model.alpha.clone()}

    rt.loop("train brac", cfg.behavior_steps + cfg.steps, step_fn, state, "brac")
    return model.eval()


class BracPolicy:
    """A BatchPolicy: env i acts with tanh(mean of pi(. | s, z_i)), z_i its task's context."""

    def __init__(self, policy: TanhGaussianPolicy, obs_norm: Normalizer, z: torch.Tensor):
        self.policy, self.obs_norm, self.z = policy, obs_norm, z
        self.device = next(policy.parameters()).device

    def __call__(self, obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        s = torch.from_numpy(self.obs_norm.normalize(np.asarray(obs, dtype=np.float32)).astype(np.float32)).to(self.device)
        z = self.z[torch.as_tensor(np.asarray(idx), dtype=torch.long)].to(self.device)
        return self.policy.act(s, z).cpu().numpy()
