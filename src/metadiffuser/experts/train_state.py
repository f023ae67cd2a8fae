"""The SAC libraries behind the expert trainer (`Backend`: SB3 here, SBX in sbx_backend.py) and the
resumable training state (weights, optimiser states and the replay buffer as safetensors tensors +
JSON, nothing pickled) of either."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from metadiffuser.checkpoint import load_checkpoint, save_checkpoint
from metadiffuser.envs.shipped_experts import SquashedGaussianActor
from metadiffuser.experts import sbx_backend
from metadiffuser.experts.config import LEGACY_DEFAULTS, config_identity
from metadiffuser.resume import load_optimizer, optimizer_tensors


def _sb3_tensors(model) -> tuple[dict[str, torch.Tensor], dict]:
    tensors = {f"policy.{k}": v for k, v in model.policy.state_dict().items()}
    groups: dict[str, list] = {}
    for name, opt in _sb3_optimizers(model):
        t, g = optimizer_tensors(name, opt)
        tensors.update(t)
        groups[name] = g
    if model.ent_coef_optimizer is not None:  # a fixed entropy coefficient has no state to keep
        tensors["log_ent_coef"] = model.log_ent_coef.detach()
    return tensors, groups


def _sb3_optimizers(model) -> list[tuple[str, Any]]:
    """SB3 SAC's optimisers; the entropy one exists only when the coefficient is tuned."""
    opts = [("actor_opt", model.actor.optimizer), ("critic_opt", model.critic.optimizer)]
    return opts + ([("ent_opt", model.ent_coef_optimizer)] if model.ent_coef_optimizer is not None else [])


def _load_sb3_tensors(model, tensors: dict[str, torch.Tensor], groups: dict) -> None:
    model.policy.load_state_dict({k[7:]: v for k, v in tensors.items() if k.startswith("policy.")})
    for name, opt in _sb3_optimizers(model):
        load_optimizer(name, opt, tensors, groups[name])
    if model.ent_coef_optimizer is not None:
        with torch.no_grad():
            model.log_ent_coef.copy_(tensors["log_ent_coef"])


def _make_sb3(env, device, threads: int, algo: str = "sac", **kwargs):
    from stable_baselines3 import SAC

    if algo != "sac":
        raise ValueError(f"the sb3 backend trains SAC only, not {algo!r}: use --backend sbx")

    return SAC("MlpPolicy", env, device=device, **kwargs)


def _sb3_actor(model, in_dim: int, act_dim: int, hidden: tuple[int, ...]) -> SquashedGaussianActor:
    return SquashedGaussianActor.from_sb3(model.actor, in_dim, act_dim, hidden)


@dataclass(frozen=True)
class Backend:
    """What differs between the SAC libraries: building the model, exporting its actor, and its state."""

    make: Callable[..., Any]  # (env, device, threads, algo=..., **learner kwargs) -> model
    actor: Callable[..., SquashedGaussianActor]  # (model, in_dim, act_dim, hidden) -> the plain actor
    state: Callable[[Any], tuple[dict[str, torch.Tensor], dict]]  # model -> (tensors, optimiser param groups)
    load_state: Callable[[Any, dict[str, torch.Tensor], dict], None]


def backend(name: str) -> Backend:
    if name == "sbx":
        # JAX keeps its optimiser state inside the pytrees: no param groups
        return Backend(sbx_backend.make, sbx_backend.actor_from_sbx, lambda m: (sbx_backend.state_tensors(m), {}), sbx_backend.load_state_tensors)
    return Backend(_make_sb3, _sb3_actor, _sb3_tensors, _load_sb3_tensors)


def save_train_state(path: Path, model, cfg) -> None:
    tensors, groups = backend(cfg.backend).state(model)
    rb = model.replay_buffer
    n = rb.buffer_size if rb.full else rb.pos
    for f in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        tensors[f"replay.{f}"] = torch.from_numpy(np.ascontiguousarray(getattr(rb, f)[:n]))
    meta = {
        "kind": "sac-train-state",
        "config": cfg.to_json(),
        "num_timesteps": int(model.num_timesteps),
        "n_updates": int(model._n_updates),
        "episode_num": int(model._episode_num),
        "replay_pos": int(rb.pos),
        "replay_full": bool(rb.full),
        "param_groups": groups,
    }
    save_checkpoint(path, tensors, meta)


def load_train_state(path: Path, model, cfg) -> int:
    tensors, meta = load_checkpoint(path, "sac-train-state")
    if config_identity(meta["config"]) != cfg.identity():
        raise ValueError(f"{path} was written by another expert config; use another --out or the same settings")
    backend(cfg.backend).load_state(model, tensors, meta["param_groups"])
    rb = model.replay_buffer
    for f in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        arr = tensors[f"replay.{f}"].numpy()
        getattr(rb, f)[: len(arr)] = arr
    rb.pos, rb.full = meta["replay_pos"], meta["replay_full"]
    model.num_timesteps = meta["num_timesteps"]
    model._n_updates = meta["n_updates"]
    model._episode_num = meta["episode_num"]
    return model.num_timesteps


# What a fine-tune must share with the run it starts from: the learner and its networks' shapes.
LEARNER_KEYS = ("env", "backend", "algo", "hidden", "critic_hidden", "layer_norm", "dropout")


def load_learner_state(run: Path, model, cfg) -> None:
    """Start `model` from another run's last learner state (networks, optimisers, entropy
    coefficient), leaving its replay buffer and step count fresh: a fine-tune. The two runs must
    share the learner and its network sizes."""
    path = Path(run) / "train_state.safetensors"
    if not path.exists():
        raise FileNotFoundError(f"init_from {run}: no train_state.safetensors there (train it with `metadiffuser expert train --out {run}`)")
    tensors, meta = load_checkpoint(path, "sac-train-state")
    src = {**LEGACY_DEFAULTS, **meta["config"]}
    mine = cfg.to_json()
    differ = [k for k in LEARNER_KEYS if json.dumps(src.get(k)) != json.dumps(mine[k])]
    if differ:
        raise ValueError(f"init_from {run} was trained with other {differ} ({ {k: src.get(k) for k in differ} }); a fine-tune keeps the learner and its sizes")
    backend(cfg.backend).load_state(model, {k: v for k, v in tensors.items() if not k.startswith("replay.")}, meta["param_groups"])
