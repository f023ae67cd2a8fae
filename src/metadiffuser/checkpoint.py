"""Checkpoints: tensors in safetensors, metadata as JSON (in the safetensors header and beside it).

Nothing is ever unpickled. `load_checkpoint` checks the file's kind and the hash of the config
sections it was trained with, so a checkpoint from another config is refused with a clear error.
Writes go to a temporary file first and are renamed into place, so an interrupted save never
leaves a truncated checkpoint behind.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file


class CheckpointError(ValueError):
    pass


def atomic_write_text(path: Path, text: str) -> None:
    """Write via a temporary file and a rename: a kill leaves the old file or the new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def save_checkpoint(path: Path, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp), metadata={"meta": json.dumps(meta)})
    os.chmod(tmp, 0o644)  # readable like any other file (the writer may create it private)
    os.replace(tmp, path)
    atomic_write_text(path.with_suffix(".json"), json.dumps(meta, indent=2))


def read_meta(path: Path) -> dict:
    try:
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get("meta")
    except (SafetensorError, OSError) as e:
        raise CheckpointError(f"{path} is not a readable safetensors checkpoint: {e}") from e
    if raw is None:
        raise CheckpointError(f"{path} has no metadata: not a metadiffuser checkpoint")
    return json.loads(raw)


def load_checkpoint(path: Path, kind: str, config_hash: str | None = None) -> tuple[dict[str, torch.Tensor], dict]:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    meta = read_meta(path)
    if meta.get("kind") != kind:
        raise CheckpointError(f"{path} holds a {meta.get('kind')!r} checkpoint, expected {kind!r}")
    if config_hash is not None and meta.get("config_hash") != config_hash:
        raise CheckpointError(
            f"{path} was trained with another config (hash {meta.get('config_hash')}, this config {config_hash}); "
            "retrain it or use the config it came with"
        )
    return load_file(str(path)), meta


def module_tensors(module: torch.nn.Module, prefix: str) -> dict[str, torch.Tensor]:
    return {f"{prefix}.{k}": v for k, v in module.state_dict().items()}


def load_module(module: torch.nn.Module, tensors: dict[str, torch.Tensor], prefix: str) -> None:
    sub = {k[len(prefix) + 1 :]: v for k, v in tensors.items() if k.startswith(prefix + ".")}
    try:
        module.load_state_dict(sub)
    except RuntimeError as e:
        raise CheckpointError(f"checkpoint weights under {prefix!r} do not fit the model: {e}") from e
