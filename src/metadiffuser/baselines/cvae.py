"""CVAE-Planner (paper section 5.2): a context-conditioned VAE in place of the diffusion model.

It generates the same normalised state-action windows [H, obs_dim + act_dim] from the current
state s_0 and the task context z, for the same receding-horizon loop: sample C latents from the
prior, decode C candidate plans, execute the first action of the one the reward model scores
highest. Trained by the ELBO (weighted reconstruction like the diffusion loss + kl_weight * KL).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from metadiffuser.config import DiffusionConfig, PlannerConfig
from metadiffuser.context.models import ContextModel
from metadiffuser.data.normalizer import TrajectoryNormalizers
from metadiffuser.data.prepare import Windows
from metadiffuser.diffusion.guidance import executed_action, return_guide
from metadiffuser.diffusion.solvers import randn_on
from metadiffuser.diffusion.train import apply_learning_rate, learning_rate, loss_weights
from metadiffuser.nn.mlp import MLP
from metadiffuser.resume import TrainRuntime


class PlanCVAE(nn.Module):
    """q(u | x, s0, z) and p(x | u, s0, z) as MLPs over the flattened plan."""

    def __init__(self, horizon: int, obs_dim: int, act_dim: int, z_dim: int, latent_dim: int = 16, hidden: int = 256):
        super().__init__()
        self.horizon, self.obs_dim, self.act_dim, self.latent_dim = horizon, obs_dim, act_dim, latent_dim
        self.context_dim = z_dim
        flat, cond = horizon * (obs_dim + act_dim), obs_dim + z_dim
        self.encoder = MLP(flat + cond, 2 * latent_dim, hidden=hidden, layers=3)
        self.decoder = MLP(latent_dim + cond, flat, hidden=hidden, layers=3)

    def encode(self, x: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.encoder(torch.cat([x.flatten(1), cond], -1)).chunk(2, dim=-1)
        return mu, logvar.clamp(-10, 5)

    def decode(self, u: torch.Tensor, cond: torch.Tensor, s0: torch.Tensor) -> torch.Tensor:
        x = self.decoder(torch.cat([u, cond], -1)).reshape(-1, self.horizon, self.obs_dim + self.act_dim)
        return _pin_first_state(x, s0)

    def loss(self, x: torch.Tensor, z: torch.Tensor, weights: torch.Tensor, kl_weight: float, generator=None) -> tuple[torch.Tensor, dict]:
        """Negative ELBO: weighted squared error (weights [H, D]) + kl_weight * KL(q || N(0, I))."""
        s0 = x[:, 0, : self.obs_dim]
        cond = torch.cat([s0, z], -1)
        mu, logvar = self.encode(x, cond)
        u = mu + (0.5 * logvar).exp() * randn_on(mu.shape, mu.device, generator)
        recon = self.decode(u, cond, s0)
        w = weights.expand_as(x)
        rec = ((recon - x).pow(2) * w).sum() / w.sum()
        kl = 0.5 * (mu.pow(2) + logvar.exp() - 1 - logvar).sum(-1).mean()
        return rec + kl_weight * kl, {"recon": float(rec.detach()), "kl": float(kl.detach())}


def _pin_first_state(x: torch.Tensor, s0: torch.Tensor) -> torch.Tensor:
    """The plan's first state is the given s_0 (as the diffusion planner pins it)."""
    out = x.clone()
    out[:, 0, : s0.shape[-1]] = s0
    return out


def train_cvae(
    cfg: DiffusionConfig,
    plans: Windows,
    z_bank: torch.Tensor,
    obs_dim: int,
    act_dim: int,
    rt: TrainRuntime,
) -> PlanCVAE:
    """The CVAE on the same plan windows and z bank as the diffusion model (same batch, steps, lr and
    learning-rate schedule)."""
    generator, device = rt.generator, rt.device
    n_tasks, n_bank, z_dim = z_bank.shape
    model = PlanCVAE(cfg.horizon, obs_dim, act_dim, z_dim, cfg.cvae_latent, cfg.cvae_hidden).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    w = loss_weights(cfg.horizon, obs_dim, act_dim, cfg.action_weight).to(device)
    w[0, :obs_dim] = 0  # s_0 is given, not generated
    weights = w
    learning_rate(cfg, 0)  # a bad schedule fails before training starts
    z_bank = z_bank.to(device)
    state = rt.state({"model": model}, {"opt": opt})

    def step_fn(step: int) -> dict[str, torch.Tensor]:
        tasks = torch.randint(0, n_tasks, (cfg.batch_size,), generator=generator)
        x0 = plans.sample(tasks, 1, generator)[:, 0].to(device)
        z = z_bank[tasks.to(device), torch.randint(0, n_bank, (cfg.batch_size,), generator=generator).to(device)]
        loss, parts = model.loss(x0, z, weights, cfg.cvae_kl_weight, generator)
        lr = apply_learning_rate(opt, cfg, step)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return {"loss": loss.detach(), "kl": parts["kl"], **lr}

    rt.loop("train cvae", cfg.steps, step_fn, state, "cvae")
    return model.eval()


class CVAEPlanner:
    """The Planner interface (plan / act / act_and_plan / warm_level) over a PlanCVAE."""

    conditional = True

    def __init__(
        self, model: PlanCVAE, norms: TrajectoryNormalizers, context: ContextModel, cfg: PlannerConfig, obs_dim: int, act_dim: int, window_return: nn.Module | None = None
    ):
        self.model, self.norms, self.context, self.cfg = model, norms, context, cfg
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.device = next(model.parameters()).device
        self.window_return = window_return
        self.scorer = return_guide(context.reward, obs_dim, window_return)
        self.guide = None

    def warm_level(self) -> None:
        return None  # one decoder pass: nothing to warm-start

    def network_calls_per_plan(self, warm: bool = True) -> int:
        return 1

    def with_config(self, cfg: PlannerConfig) -> CVAEPlanner:
        return CVAEPlanner(self.model, self.norms, self.context, cfg, self.obs_dim, self.act_dim, self.window_return)

    @torch.no_grad()
    def plan(self, obs: np.ndarray, z: torch.Tensor, generator: torch.Generator | None = None, previous=None) -> tuple[torch.Tensor, torch.Tensor]:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"planner expects observations [N, {self.obs_dim}], got {obs.shape}")
        N, C = obs.shape[0], self.cfg.n_candidates
        s0 = torch.from_numpy(self.norms.obs.normalize(obs)).to(self.device).repeat_interleave(C, dim=0)
        zz = z.to(self.device).repeat_interleave(C, dim=0)
        shape = (N * C, self.model.latent_dim)
        u = randn_on(torch.Size(shape), self.device, generator)
        x = self.model.decode(self.cfg.temperature * u, torch.cat([s0, zz], -1), s0)
        if self.cfg.clip_denoised is not None:
            x = _pin_first_state(x.clamp(-self.cfg.clip_denoised, self.cfg.clip_denoised), s0)
        scores = self.scorer.objective(x, zz)
        return x.reshape(N, C, *x.shape[1:]), scores.reshape(N, C)

    def act_and_plan(self, obs, z, generator=None, previous=None):
        plans, scores = self.plan(obs, z, generator)
        a0, best = executed_action(plans, scores, self.obs_dim, self.cfg.execute)
        return np.clip(self.norms.act.unnormalize(a0.cpu().numpy()), -1.0, 1.0), best

    def act(self, obs, z, generator=None) -> np.ndarray:
        return self.act_and_plan(obs, z, generator)[0]
