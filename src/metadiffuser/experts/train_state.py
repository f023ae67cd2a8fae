"""The SAC expert's resumable training state: weights, optimiser states and the replay buffer as
safetensors tensors + JSON (nothing pickled), for either backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from metadiffuser.checkpoint import load_checkpoint, save_checkpoint
from metadiffuser.resume import load_optimizer, optimizer_tensors


def _sb3_tensors(model) -> tuple[dict[str, torch.Tensor], dict]:
    tensors = {f"policy.{k}": v for k, v in model.policy.state_dict().items()}
    groups: dict[str, list] = {}
    for name, opt in (("actor_opt", model.actor.optimizer), ("critic_opt", model.critic.optimizer), ("ent_opt", model.ent_coef_optimizer)):
        t, g = optimizer_tensors(name, opt)
        tensors.update(t)
        groups[name] = g
    tensors["log_ent_coef"] = model.log_ent_coef.detach()
    return tensors, groups


def _load_sb3_tensors(model, tensors: dict[str, torch.Tensor], groups: dict) -> None:
    model.policy.load_state_dict({k[7:]: v for k, v in tensors.items() if k.startswith("policy.")})
    load_optimizer("actor_opt", model.actor.optimizer, tensors, groups["actor_opt"])
    load_optimizer("critic_opt", model.critic.optimizer, tensors, groups["critic_opt"])
    load_optimizer("ent_opt", model.ent_coef_optimizer, tensors, groups["ent_opt"])
    with torch.no_grad():
        model.log_ent_coef.copy_(tensors["log_ent_coef"])


def save_train_state(path: Path, model, cfg) -> None:
    groups: dict[str, list] = {}
    if cfg.backend == "sbx":
        from metadiffuser.experts.sbx_backend import state_tensors

        tensors = state_tensors(model)
    else:
        tensors, groups = _sb3_tensors(model)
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
    from metadiffuser.experts.sac import config_identity

    tensors, meta = load_checkpoint(path, "sac-train-state")
    if config_identity(meta["config"]) != cfg.identity():
        raise ValueError(f"{path} was written by another expert config; use another --out or the same settings")
    if cfg.backend == "sbx":
        from metadiffuser.experts.sbx_backend import load_state_tensors

        load_state_tensors(model, tensors)
    else:
        _load_sb3_tensors(model, tensors, meta["param_groups"])
    rb = model.replay_buffer
    for f in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        arr = tensors[f"replay.{f}"].numpy()
        getattr(rb, f)[: len(arr)] = arr
    rb.pos, rb.full = meta["replay_pos"], meta["replay_full"]
    model.num_timesteps = meta["num_timesteps"]
    model._n_updates = meta["n_updates"]
    model._episode_num = meta["episode_num"]
    return model.num_timesteps
