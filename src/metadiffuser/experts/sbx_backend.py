"""SBX (the JAX implementation of SB3's SAC, `sbx-rl`) as the expert trainer's faster backend.

SBX keeps its networks and optimisers as JAX pytrees (flax TrainStates) and uses SB3's replay
buffer and learn loop, so only the state (de)serialisation and the actor export differ from the
SB3 path. Pytree leaves are stored as safetensors tensors named by their tree path; a resume
flattens a fresh model's state, puts each saved leaf back by path (cast to the fresh leaf's
dtype: PRNG keys are stored widened to int64) and rebuilds the tree, so nothing is pickled.
"""

from __future__ import annotations

import os

import numpy as np
import torch
from torch import nn

from metadiffuser.envs.shipped_experts import SquashedGaussianActor

STATES = ("actor_state", "qf_state", "ent_coef_state", "key")


def limit_threads(threads: int) -> None:
    """JAX reads its CPU thread settings once, at import: set them before the first import."""
    if threads > 0 and "XLA_FLAGS" not in os.environ:
        os.environ["XLA_FLAGS"] = f"--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads={threads}"


def _states(model) -> dict:
    return {"actor_state": model.policy.actor_state, "qf_state": model.policy.qf_state, "ent_coef_state": model.ent_coef_state, "key": model.key}


def _set_states(model, states: dict) -> None:
    model.policy.actor_state = states["actor_state"]
    model.policy.qf_state = states["qf_state"]
    model.ent_coef_state = states["ent_coef_state"]
    model.key = states["key"]


def state_tensors(model) -> dict[str, torch.Tensor]:
    """Every leaf of the SBX model's training state, named `sbx.<state><tree path>`."""
    import jax

    out = {}
    for name, tree in _states(model).items():
        for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
            arr = np.asarray(leaf)
            if arr.dtype == np.uint32:  # PRNG keys: safetensors' torch side has no uint32 arithmetic
                arr = arr.astype(np.int64)
            out[f"sbx.{name}{jax.tree_util.keystr(path)}"] = torch.from_numpy(np.array(arr, copy=True))
    return out


def load_state_tensors(model, tensors: dict[str, torch.Tensor], groups: dict | None = None) -> None:
    """Put saved leaves into the model's state trees; a missing leaf is a clear error."""
    import jax
    import jax.numpy as jnp

    restored = {}
    for name, tree in _states(model).items():
        leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
        new = []
        for path, leaf in leaves:
            key = f"sbx.{name}{jax.tree_util.keystr(path)}"
            if key not in tensors:
                raise ValueError(f"SBX training state lacks {key}: it was written by another network layout")
            new.append(jnp.asarray(tensors[key].numpy().astype(np.asarray(leaf).dtype)))
        restored[name] = jax.tree_util.tree_unflatten(treedef, new)
    _set_states(model, restored)


def make(env, device, threads: int, **kwargs):
    limit_threads(threads)
    try:
        from sbx import SAC
    except ImportError as e:
        raise ImportError("the sbx backend needs `pip install sbx-rl` (or choose --backend sb3)") from e
    return SAC("MlpPolicy", env, **kwargs)  # JAX places itself; `device` is SB3's


def actor_from_sbx(model, in_dim: int, act_dim: int, hidden: tuple[int, ...]) -> SquashedGaussianActor:
    """The plain torch actor with SBX's weights (flax Dense kernels are [in, out]: transposed)."""
    params = model.policy.actor_state.params["params"]
    dense = [params[f"Dense_{i}"] for i in range(len(hidden) + 2)]  # trunk..., mean, log_std
    actor = SquashedGaussianActor(in_dim, act_dim, hidden)
    dst = [m for m in actor.trunk if isinstance(m, nn.Linear)] + [actor.mu, actor.log_std]
    with torch.no_grad():
        for d, s in zip(dst, dense):
            d.weight.copy_(torch.from_numpy(np.asarray(s["kernel"]).T.copy()))
            d.bias.copy_(torch.from_numpy(np.asarray(s["bias"]).copy()))
    return actor
