"""Where the shipped expert and medium actors live, and how they are found.

    src/metadiffuser/experts/weights/<family>/expert.safetensors (+ .json)
    src/metadiffuser/experts/weights/<family>/medium.safetensors (+ .json)

They are produced by `metadiffuser expert train` + `metadiffuser expert export`.
"""

from __future__ import annotations

from pathlib import Path

from metadiffuser.experts.actor import SquashedGaussianActor, load_actor

WEIGHTS_DIR = Path(__file__).parent / "weights"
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
