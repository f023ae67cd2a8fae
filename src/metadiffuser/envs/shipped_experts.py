"""The shipped expert policies of the MuJoCo families: the Oracle and the source of their data.

A SAC expert's actor as a plain module (stable-baselines3's is an MLP trunk, a mean head and a log-std
head; its deterministic action is tanh(mean)). Only these weights are kept (safetensors + JSON), so a
task family loads its expert with neither SB3 nor pickle. Where they live:

    src/metadiffuser/experts/weights/<family>/expert.safetensors (+ .json)
    src/metadiffuser/experts/weights/<family>/medium.safetensors (+ .json)

They are produced by `metadiffuser expert train` + `metadiffuser expert export` (metadiffuser.experts),
which sits above the task families and writes what this module reads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from metadiffuser.checkpoint import load_checkpoint, save_checkpoint


class SquashedGaussianActor(nn.Module):
    def __init__(self, in_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        layers: list[nn.Module] = []
        d = in_dim
        for h in hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        self.trunk = nn.Sequential(*layers)
        self.mu = nn.Linear(d, act_dim)
        self.log_std = nn.Linear(d, act_dim)
        self.in_dim, self.act_dim, self.hidden = in_dim, act_dim, tuple(hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Deterministic action tanh(mean) in [-1, 1]."""
        return torch.tanh(self.mu(self.trunk(x)))

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        if x.shape[-1] != self.in_dim:
            raise ValueError(f"expert input has {x.shape[-1]} features, the actor expects {self.in_dim}")
        return self(x).numpy().astype(np.float64)

    @classmethod
    def from_sb3(cls, sb3_actor, in_dim: int, act_dim: int, hidden: tuple[int, ...]) -> SquashedGaussianActor:
        """Copy the weights of an SB3 SAC actor (latent_pi Linear layers, mu, log_std)."""
        actor = cls(in_dim, act_dim, hidden)
        src = [m for m in sb3_actor.latent_pi if isinstance(m, nn.Linear)]
        dst = [m for m in actor.trunk if isinstance(m, nn.Linear)]
        if len(src) != len(dst):
            raise ValueError(f"SB3 actor has {len(src)} hidden layers, expected {len(dst)}")
        with torch.no_grad():
            for s, d in zip([*src, sb3_actor.mu, sb3_actor.log_std], [*dst, actor.mu, actor.log_std]):
                d.weight.copy_(s.weight.detach().cpu())
                d.bias.copy_(s.bias.detach().cpu())
        return actor


def save_actor(path: Path, actor: SquashedGaussianActor, meta: dict) -> None:
    full = {**meta, "kind": "sac-actor", "in_dim": actor.in_dim, "act_dim": actor.act_dim, "hidden": list(actor.hidden)}
    save_checkpoint(path, {k: v for k, v in actor.state_dict().items()}, full)


def load_actor(path: Path, family: str | None = None) -> tuple[SquashedGaussianActor, dict]:
    tensors, meta = load_checkpoint(path, "sac-actor")
    if family is not None and meta.get("family") != family:
        raise ValueError(f"{path} is an expert of {meta.get('family')!r}, not of {family!r}")
    actor = SquashedGaussianActor(meta["in_dim"], meta["act_dim"], tuple(meta["hidden"]))
    actor.load_state_dict(tensors)
    return actor.eval(), meta

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "experts" / "weights"  # package data
ROLES = ("expert", "medium")


def shipped_path(family: str, role: str, root: Path | None = None) -> Path:
    if role not in ROLES:
        raise ValueError(f"unknown expert role {role!r}; choose from {ROLES}")
    return Path(root or WEIGHTS_DIR) / family / f"{role}.safetensors"


def load_shipped_actor(family: str, role: str, root: Path | None = None) -> SquashedGaussianActor:
    path = shipped_path(family, role, root)
    if not path.exists():
        raise FileNotFoundError(
            f"no shipped {role} policy for {family} at {path}; train one with "
            f"`metadiffuser expert train --env {family}` and `metadiffuser expert export --env {family}`"
        )
    return load_actor(path, family)[0]
