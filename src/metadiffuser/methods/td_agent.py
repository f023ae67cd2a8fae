"""The TD-learning baselines of the paper's Tables 1-3 (`agent = focal | corro`): BRAC with value
penalty (baselines/brac.py) on a task encoder trained apart from the TD losses.

    focal   FOCAL (Li et al. 2021): per-transition encoder, distance metric learning
    corro   CORRO (Yuan & Lu 2022): per-transition encoder, InfoNCE with relabelled negatives

    pretrain   the agent's encoder (whatever `context.encoder` says: the agent fixes it)
               -> seed_<s>/<agent>_context.safetensors, beside a planner's context.safetensors
    train      the z bank from that encoder, then BRAC on the training tasks' `td.train_qualities`
               data -> seed_<s>/<agent>.safetensors (the actor and the state normaliser)
    load       a TDAgent: z of each test task from its warm-start data (`eval.context_windows`
               windows, as the planner's), the actor's deterministic action

Both reuse the planner's context training, z bank, data, normalisers and meta-test code; only the
encoder's objective and the policy differ.
"""

from __future__ import annotations

import numpy as np
import torch

from metadiffuser.baselines.brac import Brac, BracPolicy, TanhGaussianPolicy, Transitions, train_brac
from metadiffuser.checkpoint import load_module, module_tensors
from metadiffuser.config import Config, with_overrides
from metadiffuser.config_compat import AGENT_ENCODERS
from metadiffuser.context.models import ContextModel
from metadiffuser.context.z_bank import learned_z_bank
from metadiffuser.data.episodes import TaskDataset
from metadiffuser.data.normalizer import Normalizer, TrajectoryNormalizers
from metadiffuser.data.storage import load_datasets
from metadiffuser.evaluation.rollout import infer_contexts
from metadiffuser.loading import context_data, train_data
from metadiffuser.methods.components import context_of
from metadiffuser.methods.planner_agent import pretrain_to
from metadiffuser.methods.specs import AgentSpec
from metadiffuser.runs import RunDir, family_of, load_stage_checkpoint, locked
from metadiffuser.runtime import Log, resolve_device, seed_everything
from metadiffuser.stage import StageJob

SECTIONS = ("data", "context", "td")


def agent_config(cfg: Config, encoder: str) -> Config:
    """`cfg` with the agent's own encoder: what its stages hash and train with."""
    return with_overrides(cfg, {"context.encoder": encoder})


def transitions_of(datasets: list[TaskDataset], task_ids: list[int], obs_norm: Normalizer) -> Transitions:
    """Every transition of the given training-task datasets; dataset k is task task_ids[k] of the z bank."""
    if len(task_ids) != len(datasets):
        raise ValueError(f"{len(datasets)} datasets but {len(task_ids)} task ids")
    parts: dict[str, list] = {k: [] for k in ("obs", "act", "rew", "next_obs", "done", "task")}
    for i, ds in zip(task_ids, datasets):
        for e in ds.episodes:
            parts["obs"].append(e.observations[:-1])
            parts["next_obs"].append(e.observations[1:])
            parts["act"].append(e.actions)
            parts["rew"].append(e.rewards)
            parts["done"].append(e.terminations.astype(np.float32))
            parts["task"].append(np.full(len(e), i))

    def cat(name: str, dtype: type = np.float32) -> torch.Tensor:
        return torch.from_numpy(np.concatenate(parts[name]).astype(dtype))

    return Transitions(
        obs=torch.from_numpy(obs_norm.normalize(cat("obs").numpy()).astype(np.float32)),
        act=cat("act"),
        rew=cat("rew"),
        next_obs=torch.from_numpy(obs_norm.normalize(cat("next_obs").numpy()).astype(np.float32)),
        done=cat("done"),
        task=cat("task", np.int64),
    )


class TDAgent:
    """A trained TD baseline as an evaluation Agent."""

    def __init__(self, cfg: Config, actor: TanhGaussianPolicy, context: ContextModel, norms: TrajectoryNormalizers, obs_dim: int, act_dim: int, z_norm: Normalizer | None = None):
        self.cfg, self.actor, self.context, self.norms, self.z_norm = cfg, actor, context, norms, z_norm
        self.obs_dim, self.act_dim = obs_dim, act_dim

    def policy_for(self, z: torch.Tensor, episodes_per_task: int) -> BracPolicy:
        """The batch policy for given task contexts z [n_tasks, z_dim] (env i: task i // E), standardised
        as the z bank was in training (`td.z_norm`)."""
        z = self.z_norm.normalize(z) if self.z_norm is not None else z
        return BracPolicy(self.actor, self.norms.obs, z.repeat_interleave(episodes_per_task, 0))

    def policy(self, warm: list[TaskDataset], episodes_per_task: int, generator: torch.Generator) -> BracPolicy:
        z = infer_contexts(self.context, warm, self.norms, self.cfg.eval.context_windows, self.obs_dim, self.act_dim, generator)
        return self.policy_for(z, episodes_per_task)


ENCODER_OF = AGENT_ENCODERS  # each TD agent and the encoder it fixes
Z_NORM = "z_norm"  # checkpoint prefix of the z standardisation (`td.z_norm`)


def z_normalizer(z_bank: torch.Tensor) -> Normalizer:
    """Per-dimension mean and std of every z in the bank [n_tasks, size, z_dim]: what `td.z_norm`
    divides z by, in training and at meta-test alike."""
    return Normalizer.fit(z_bank.detach().cpu().numpy())


def context_name(agent: str) -> str:
    """The checkpoint name of a TD agent's own encoder in seed_<s>/."""
    return f"{agent}_context"


def context_config(cfg: Config, name: str) -> Config:
    """`cfg` as the context checkpoint `name` was trained with: a TD agent's (`<agent>_context`)
    with that agent's encoder, the planner's (`context`) as it is."""
    for agent, encoder in ENCODER_OF.items():
        if name == context_name(agent):
            return agent_config(cfg, encoder)
    return cfg


def _spec(name: str) -> AgentSpec:
    encoder, ctx_name = ENCODER_OF[name], context_name(name)

    @locked("pretrain")
    def pretrain(cfg: Config, run: RunDir, seed: int, force: bool = False, log: Log = print, progress: bool = True) -> None:
        pretrain_to(agent_config(cfg, encoder), run, seed, ctx_name, force, log, progress)

    @locked("train")
    def train(cfg: Config, run: RunDir, seed: int, force: bool = False, log: Log = print, progress: bool = True) -> None:
        cfg = agent_config(cfg, encoder)
        job = StageJob(cfg, run, seed, name, name, SECTIONS, force, log, progress)
        if not job.pending():
            return
        context, norms = context_of(cfg, run, seed, resolve_device(cfg.device), ctx_name)
        family, tasks, by_q = train_data(cfg, run)
        windows, _ = context_data(cfg, family, by_q, norms)
        gen = seed_everything(seed + 3)
        z_bank = learned_z_bank(context, windows, len(tasks), len(cfg.context.train_qualities), cfg.td.z_bank, cfg.td.z_windows, gen)
        datasets = [ds for q in cfg.td.train_qualities for ds in load_datasets(run.data, family, tasks, q)]
        data = transitions_of(datasets, [k % len(tasks) for k in range(len(datasets))], norms.obs)  # quality-major
        z_norm = z_normalizer(z_bank) if cfg.td.z_norm else None
        z_bank = z_norm.normalize(z_bank) if z_norm is not None else z_bank
        with job.training(gen) as rt:
            model = train_brac(cfg.td, data, z_bank, Brac(family.obs_dim, family.act_dim, cfg.context.z_dim, cfg.td), rt)
            extra = z_norm.state_dict(Z_NORM) if z_norm is not None else {}
            job.save({**module_tensors(model.policy, "policy"), **norms.state_dict(), **extra}, job.meta(family, rt.seconds(), alpha=float(model.alpha)))

    def load(cfg: Config, run: RunDir, seed: int, device: torch.device) -> TDAgent:
        cfg = agent_config(cfg, encoder)
        context, _ = context_of(cfg, run, seed, device, ctx_name)
        tensors, meta = load_stage_checkpoint(cfg, run.ckpt(seed, name), name, SECTIONS)
        policy = TanhGaussianPolicy(meta["obs_dim"], meta["act_dim"], cfg.context.z_dim, cfg.td.hidden, cfg.td.layers)
        load_module(policy, tensors, "policy")
        family = family_of(cfg)
        z_norm = Normalizer.from_state_dict(tensors, Z_NORM) if cfg.td.z_norm else None
        return TDAgent(cfg, policy.to(device).eval(), context, TrajectoryNormalizers.from_state_dict(tensors), family.obs_dim, family.act_dim, z_norm)

    return AgentSpec(name, sections=SECTIONS, stages=(("pretrain", pretrain), ("train", train)), load=load, method=lambda cfg: name)


FOCAL = _spec("focal")
CORRO = _spec("corro")
