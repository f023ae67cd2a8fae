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

# The training-state trees each learner keeps on its policy (CrossQ: no target network, batch
# statistics inside its states; TQC: one state per quantile critic), then on the model itself.
POLICY_STATES = ("actor_state", "qf_state", "qf1_state", "qf2_state")
MODEL_STATES = ("ent_coef_state", "key")
BATCH_RENORM_EPS = 1e-3  # sbx.common.jax_layers.BatchRenorm's epsilon


def limit_threads(threads: int) -> None:
    """JAX reads its CPU thread settings once, at import: set them before the first import."""
    if threads > 0 and "XLA_FLAGS" not in os.environ:
        os.environ["XLA_FLAGS"] = f"--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads={threads}"


def _states(model) -> dict:
    """Every state tree of the model, by name (SAC's names are those of checkpoints written before
    other learners existed, so those resume unchanged)."""
    out = {name: getattr(model.policy, name) for name in POLICY_STATES if hasattr(model.policy, name)}
    return out | {name: getattr(model, name) for name in MODEL_STATES}


def _set_states(model, states: dict) -> None:
    for name, tree in states.items():
        setattr(model.policy if name in POLICY_STATES else model, name, tree)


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


def make(env, device, threads: int, algo: str = "sac", **kwargs):
    limit_threads(threads)
    try:
        import sbx
    except ImportError as e:
        raise ImportError("the sbx backend needs `pip install sbx-rl` (or choose --backend sb3)") from e
    learner = {"sac": sbx.SAC, "crossq": sbx.CrossQ, "tqc": sbx.TQC}[algo]
    return learner("MlpPolicy", env, **kwargs)  # JAX places itself; `device` is SB3's


def _dense_layers(model, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The actor's Dense layers (trunk..., mean, log_std) as ([in, out] kernel, bias), with any batch
    renorm (CrossQ: before each Dense of the trunk, in its evaluation form, an affine map from the
    running statistics) folded into the Dense that follows it."""
    state = model.policy.actor_state
    params = state.params.get("params", state.params)  # SAC / TQC nest them once more than CrossQ
    dense = [(np.asarray(params[f"Dense_{i}"]["kernel"], np.float64), np.asarray(params[f"Dense_{i}"]["bias"], np.float64)) for i in range(n)]
    if "BatchRenorm_0" not in params:
        return dense
    stats = state.batch_stats

    def affine(i: int) -> tuple[np.ndarray, np.ndarray]:
        bn, st = params[f"BatchRenorm_{i}"], stats[f"BatchRenorm_{i}"]
        a = np.asarray(bn["scale"], np.float64) / np.sqrt(np.asarray(st["var"], np.float64) + BATCH_RENORM_EPS)
        return a, np.asarray(bn["bias"], np.float64) - np.asarray(st["mean"], np.float64) * a

    out = []
    for i, (w, b) in enumerate(dense):
        a, c = affine(min(i, n - 2))  # the last renorm feeds both heads
        out.append((a[:, None] * w, b + c @ w))
    return out


def actor_from_sbx(model, in_dim: int, act_dim: int, hidden: tuple[int, ...]) -> SquashedGaussianActor:
    """The plain torch actor with SBX's weights (flax Dense kernels are [in, out]: transposed)."""
    actor = SquashedGaussianActor(in_dim, act_dim, hidden)
    dst = [m for m in actor.trunk if isinstance(m, nn.Linear)] + [actor.mu, actor.log_std]
    with torch.no_grad():
        for d, (w, b) in zip(dst, _dense_layers(model, len(hidden) + 2)):
            d.weight.copy_(torch.from_numpy(w.T.astype(np.float32)))
            d.bias.copy_(torch.from_numpy(b.astype(np.float32)))
    return actor
