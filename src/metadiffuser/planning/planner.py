"""Receding-horizon planning with the conditional diffusion model (paper section 4.3).

One call plans for N parallel episodes at once: the current states are pinned as s_0, C
candidate plans per episode are denoised with classifier-free guidance (conditional and
unconditional passes batched into one forward) and the dual guide, and the first action of
each episode's best candidate (highest predicted return J) is returned.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from metadiffuser.config import PlannerConfig
from metadiffuser.context.models import ContextModel
from metadiffuser.data.normalizer import TrajectoryNormalizers
from metadiffuser.diffusion.guidance import Guide, cfg_combine, dual_guide, executed_action, return_guide
from metadiffuser.diffusion.process import GaussianDiffusion
from metadiffuser.diffusion.solvers import SolverOptions, randn_on, sample, timesteps
from metadiffuser.diffusion.train import first_state_mask
from metadiffuser.nn.noise_model import NoiseModel


def solver_options(cfg: PlannerConfig) -> SolverOptions:
    return SolverOptions(
        solver=cfg.solver,
        sample_steps=cfg.sample_steps,
        eta=cfg.eta,
        temperature=cfg.temperature,
        clip_denoised=cfg.clip_denoised,
        guide_scale=cfg.guide_scale,
        guide_on=cfg.guide_on,
        t_stopgrad=cfg.t_stopgrad,
        guide_space=cfg.guide_space,
        lower_order_final=cfg.lower_order_final,
    )


class Planner:
    def __init__(
        self,
        model: NoiseModel,
        diffusion: GaussianDiffusion,
        norms: TrajectoryNormalizers,
        context: ContextModel,
        cfg: PlannerConfig,
        obs_dim: int,
        act_dim: int,
        conditional: bool = True,
        uncond_trained: bool = True,
        window_return: torch.nn.Module | None = None,
    ):
        self.model, self.diffusion, self.norms, self.context, self.cfg = model, diffusion, norms, context, cfg
        self.window_return = window_return  # J over the whole window (reward_arch unet), else sum_t R
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.conditional = conditional
        # A model trained with context dropout beta = 0 has never seen the null context: its
        # unconditional output is untrained, so classifier-free guidance is off (omega acts as 1).
        self.uncond_trained = uncond_trained
        self.opts = solver_options(cfg)
        self.device = next(model.parameters()).device
        self.mask = first_state_mask(model.horizon, obs_dim, act_dim).to(self.device)
        self.scorer = return_guide(context.reward, obs_dim, window_return)
        # Without a context (UDiffuser) nothing task-specific may steer the plan: no guide, no scoring.
        use_guide = conditional and cfg.guide_scale != 0
        self.guide: Guide | None = dual_guide(context.reward, context.dynamics, obs_dim, cfg.lam, window_return) if use_guide else None

    def with_config(self, cfg: PlannerConfig) -> Planner:
        """The same trained models planning with other settings (solver, steps, omega, ...)."""
        return Planner(self.model, self.diffusion, self.norms, self.context, cfg, self.obs_dim, self.act_dim, self.conditional, self.uncond_trained, self.window_return)

    def network_batch(self, n_envs: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Inputs (x, k, z) of the size of one batched noise-model call when planning for n_envs
        episodes (C candidates each, CFG's two branches in one batch): what a timing needs."""
        B = n_envs * self.cfg.n_candidates * (2 if self.conditional and self.cfg.omega != 1.0 else 1)
        x = torch.randn(B, self.model.horizon, self.obs_dim + self.act_dim, device=self.device)
        k = torch.zeros(B, dtype=torch.long, device=self.device)
        z = torch.randn(B, self.model.context_dim, device=self.device) if self.conditional else None
        return x, k, z

    def network_calls_per_plan(self, warm: bool = True) -> int:
        """Noise-model evaluations one plan needs (CFG's two branches share one batched call);
        with `warm`, a warm-started re-plan's (every step after an episode's first)."""
        return len(timesteps(self.diffusion, self.opts, self.warm_level() if warm else None))

    def denoiser(self, z: torch.Tensor) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """x, k -> network output, with classifier-free guidance folded in."""
        omega = self.cfg.omega if self.uncond_trained else 1.0

        def fn(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
            if not self.conditional:
                return self.model(x, k, None)
            if omega == 1.0:
                return self.model(x, k, z)
            B = x.shape[0]
            keep = torch.cat([torch.ones(B, device=x.device), torch.zeros(B, device=x.device)])
            out = self.model(torch.cat([x, x]), torch.cat([k, k]), torch.cat([z, z]), keep)
            return cfg_combine(out[:B], out[B:], omega)

        return fn

    def warm_level(self) -> int | None:
        """The diffusion level a warm-started re-plan restarts from (None: warm start off)."""
        f = self.cfg.replan_from
        if f <= 0:
            return None
        return min(self.diffusion.K - 1, max(0, round(f * self.diffusion.K) - 1))

    def warm_init(self, previous: torch.Tensor, generator: torch.Generator | None) -> tuple[torch.Tensor, int]:
        """The previous plans [N*C, H, D] shifted one step ahead (last row repeated) and
        re-noised to `warm_level()`: where a re-plan starts instead of pure noise."""
        k = self.warm_level()
        if k is None:
            raise ValueError("warm_init needs planner.replan_from > 0 (a warm-start level)")
        shifted = torch.cat([previous[:, 1:], previous[:, -1:]], dim=1)
        kt = torch.full((shifted.shape[0],), k, dtype=torch.long, device=shifted.device)
        return self.diffusion.q_sample(shifted, kt, randn_on(shifted.shape, shifted.device, generator)), k

    @torch.no_grad()
    def plan(
        self, obs: np.ndarray, z: torch.Tensor, generator: torch.Generator | None = None, previous: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised plans [N, C, H, D] and their predicted returns [N, C].

        `previous` [N, H, D]: each episode's last executed plan; with `replan_from > 0` every
        candidate starts from it (shifted and re-noised) instead of from pure noise."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"planner expects observations [N, {self.obs_dim}], got {obs.shape}")
        if z.shape[0] != obs.shape[0]:
            raise ValueError(f"got {obs.shape[0]} observations but {z.shape[0]} contexts")
        N, C = obs.shape[0], self.cfg.n_candidates
        H, D = self.model.horizon, self.obs_dim + self.act_dim
        s0 = torch.from_numpy(self.norms.obs.normalize(obs)).to(self.device)
        cond = torch.zeros(N * C, H, D, device=self.device)
        cond[:, 0, : self.obs_dim] = s0.repeat_interleave(C, dim=0)
        zz = z.to(self.device).repeat_interleave(C, dim=0)
        x_init, k_start = None, None
        if previous is not None and self.warm_level() is not None:
            if previous.shape != (N, H, D):
                raise ValueError(f"previous plans must have shape {(N, H, D)}, got {tuple(previous.shape)}")
            x_init, k_start = self.warm_init(previous.to(self.device).repeat_interleave(C, dim=0), generator)
        x = sample(self.denoiser(zz), self.diffusion, cond, self.mask, self.opts, self.guide, zz, generator, x_init, k_start)
        scores = self.scorer.objective(x, zz) if self.conditional else torch.zeros(x.shape[0], device=x.device)
        return x.reshape(N, C, H, D), scores.reshape(N, C)

    def act(self, obs: np.ndarray, z: torch.Tensor, generator: torch.Generator | None = None) -> np.ndarray:
        """[N, act_dim] actions in the env's units: the first action of each best plan."""
        return self.act_and_plan(obs, z, generator)[0]

    def act_and_plan(
        self, obs: np.ndarray, z: torch.Tensor, generator: torch.Generator | None = None, previous: torch.Tensor | None = None
    ) -> tuple[np.ndarray, torch.Tensor]:
        """Actions [N, act_dim] and the executed (best) plans [N, H, D], normalised."""
        plans, scores = self.plan(obs, z, generator, previous)
        a0, best = executed_action(plans, scores, self.obs_dim, self.cfg.execute)
        return np.clip(self.norms.act.unnormalize(a0.cpu().numpy()), -1.0, 1.0), best


class ReplanningPolicy:
    """Receding-horizon control over parallel episodes that remembers each episode's last
    plan, so that `replan_from > 0` warm-starts every re-plan from it (env indices as in
    `run_episodes`; the first step of an episode always plans from noise)."""

    def __init__(self, planner: Planner, z_env: torch.Tensor, generator: torch.Generator | None = None):
        self.planner, self.z_env, self.generator = planner, z_env, generator
        self.plans: torch.Tensor | None = None

    def __call__(self, obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        idx_t = torch.as_tensor(np.asarray(idx), dtype=torch.long)
        warm = self.planner.warm_level() is not None and self.plans is not None
        previous = self.plans[idx_t] if warm and self.plans is not None else None
        actions, best = self.planner.act_and_plan(obs, self.z_env[idx_t], self.generator, previous)
        if self.plans is None:
            self.plans = torch.zeros(len(self.z_env), *best.shape[1:], device=best.device)
        self.plans[idx_t] = best
        return actions
