"""The plan generators of the planner agent (`diffusion.generator`): diffusion and CVAE."""

from __future__ import annotations

from collections.abc import Callable

import torch

from metadiffuser.baselines.cvae import CVAEPlanner, PlanCVAE, train_cvae
from metadiffuser.checkpoint import load_module
from metadiffuser.config import Config
from metadiffuser.context.models import ContextModel
from metadiffuser.context.window_reward import WindowReturnModel
from metadiffuser.data.normalizer import TrajectoryNormalizers
from metadiffuser.diffusion.process import GaussianDiffusion
from metadiffuser.diffusion.train import build_noise_model, train_diffusion
from metadiffuser.methods.specs import GeneratorSpec
from metadiffuser.planning.planner import Planner


def _unet_window_return(cfg: Config, obs_dim: int, act_dim: int) -> WindowReturnModel:
    """The appendix's U-Net half over an H-step plan window, at the generator's width."""
    return WindowReturnModel(cfg.diffusion.horizon, obs_dim + act_dim, cfg.context.z_dim, dim=cfg.diffusion.dim, dim_mults=tuple(cfg.diffusion.dim_mults))


# `context.reward_arch` -> the separate model of J over a whole plan window it builds, trained beside
# the generator; None: J is the context model's per-step R summed over the window (eq. 7).
WINDOW_RETURN: dict[str, Callable[[Config, int, int], WindowReturnModel] | None] = {"mlp": None, "unet": _unet_window_return}


def has_window_return(cfg: Config) -> bool:
    return WINDOW_RETURN[cfg.context.reward_arch] is not None


def fresh_window_return(cfg: Config, obs_dim: int, act_dim: int) -> WindowReturnModel:
    """A fresh window-return model of the config's reward architecture (which must have one)."""
    build = WINDOW_RETURN[cfg.context.reward_arch]
    if build is None:
        raise ValueError(f"context.reward_arch {cfg.context.reward_arch!r} has no window-return model")
    return build(cfg, obs_dim, act_dim)


def load_window_return(cfg: Config, tensors: dict, obs_dim: int, act_dim: int, device: torch.device) -> WindowReturnModel | None:
    """The trained window-return model of the run (None where its reward architecture has none)."""
    if not has_window_return(cfg):
        return None
    model = fresh_window_return(cfg, obs_dim, act_dim)
    load_module(model, tensors, "window_reward")
    return model.to(device).eval()


def _diffusion_planner(cfg: Config, tensors: dict, meta: dict, context: ContextModel, norms: TrajectoryNormalizers, device: torch.device) -> Planner:
    d = cfg.diffusion
    model = build_noise_model(d, meta["obs_dim"], meta["act_dim"], meta["z_dim"])
    load_module(model, tensors, "ema")
    diffusion = GaussianDiffusion(d.n_steps, d.schedule, d.predict_epsilon)
    # beta = 1 never showed the model a context (UDiffuser); beta = 0 never trained its null branch
    wr = load_window_return(cfg, tensors, meta["obs_dim"], meta["act_dim"], device)
    o, a = meta["obs_dim"], meta["act_dim"]
    return Planner(model.to(device).eval(), diffusion, norms, context, cfg.planner, o, a, conditional=d.beta < 1.0, uncond_trained=d.beta > 0, window_return=wr)


def _cvae_planner(cfg: Config, tensors: dict, meta: dict, context: ContextModel, norms: TrajectoryNormalizers, device: torch.device) -> CVAEPlanner:
    d = cfg.diffusion
    cvae = PlanCVAE(d.horizon, meta["obs_dim"], meta["act_dim"], meta["z_dim"], d.cvae_latent, d.cvae_hidden)
    load_module(cvae, tensors, "ema")
    wr = load_window_return(cfg, tensors, meta["obs_dim"], meta["act_dim"], device)
    return CVAEPlanner(cvae.to(device).eval(), norms, context, cfg.planner, meta["obs_dim"], meta["act_dim"], wr)


DIFFUSION = GeneratorSpec(
    "diffusion",
    train=lambda *args: train_diffusion(*args)[0],
    planner=_diffusion_planner,
    method=lambda cfg: "udiffuser" if cfg.diffusion.beta >= 1.0 else "metadiffuser",  # beta = 1: the paper's UDiffuser
)
CVAE = GeneratorSpec("cvae", train=train_cvae, planner=_cvae_planner, method=lambda cfg: "cvae-planner")
