"""The Prompt-DT baseline (`agent = prompt-dt`): one stage, `train`, on the training tasks' expert
trajectories -> seed_<s>/prompt_dt.safetensors; no context model."""

from __future__ import annotations

import numpy as np
import torch

from metadiffuser.baselines.prompt_dt import PromptDT, PromptDTPolicy, Segments, train_prompt_dt
from metadiffuser.checkpoint import load_module, module_tensors
from metadiffuser.config import Config
from metadiffuser.data.episodes import TaskDataset
from metadiffuser.data.normalizer import Normalizer
from metadiffuser.data.prepare import fit_normalizers
from metadiffuser.data.storage import load_datasets
from metadiffuser.methods.specs import AgentSpec
from metadiffuser.runs import RunDir, family_of, load_stage_checkpoint, locked
from metadiffuser.runtime import Log, seed_everything
from metadiffuser.stage import StageJob

SECTIONS = ("data", "prompt_dt")


def warm_start_prompts(
    warm: list[TaskDataset], episodes_per_task: int, obs_norm: Normalizer, return_scale: float, prompt_len: int, generator: torch.Generator
) -> dict[str, torch.Tensor]:
    """One prompt per test episode (env j = task j // E), cut from its task's warm-start data."""
    seg = Segments.from_datasets(warm, obs_norm, return_scale)
    tasks = torch.arange(len(warm)).repeat_interleave(episodes_per_task)
    return seg.sample(tasks, prompt_len, generator, full=True)


class PromptDTAgent:
    """A trained Prompt-DT as an evaluation Agent: each test task's prompt is a segment of its
    warm-start data; `meta` holds the return scale and the fixed target return of training."""

    def __init__(self, model: PromptDT, obs_norm: Normalizer, meta: dict):
        self.model, self.obs_norm, self.meta = model, obs_norm, meta

    def policy(self, warm: list[TaskDataset], episodes_per_task: int, generator: torch.Generator) -> PromptDTPolicy:
        scale = self.meta["return_scale"]
        prompts = warm_start_prompts(warm, episodes_per_task, self.obs_norm, scale, self.model.prompt_len, generator)
        return PromptDTPolicy(self.model, self.obs_norm, prompts, self.meta["target_return"], scale)


@locked("prompt_dt")
def train(cfg: Config, run: RunDir, seed: int, force: bool = False, log: Log = print, progress: bool = True) -> None:
    job = StageJob(cfg, run, seed, "prompt-dt", "prompt_dt", SECTIONS, force, log, progress)
    if not job.pending():
        return
    family = family_of(cfg)
    expert = load_datasets(run.data, family, family.train_tasks(), "expert")
    obs_norm = fit_normalizers(expert).obs
    returns = np.array([e.episode_return for ds in expert for e in ds.episodes])
    scale = float(max(np.abs(returns).max(), 1e-6))
    segments = Segments.from_datasets(expert, obs_norm, scale)
    model = PromptDT(family.obs_dim, family.act_dim, cfg.prompt_dt, family.episode_length)
    with job.training(seed_everything(seed + 2)) as rt:
        model = train_prompt_dt(cfg.prompt_dt, segments, len(expert), model, rt)
        # a fixed target return, as the original's per-env constant
        meta = job.meta(family, rt.seconds(), max_ep_len=family.episode_length, return_scale=scale, target_return=float(returns.max()))
        job.save({**module_tensors(model, "model"), **obs_norm.state_dict("obs")}, meta)


def load(cfg: Config, run: RunDir, seed: int, device: torch.device) -> PromptDTAgent:
    tensors, meta = load_stage_checkpoint(cfg, run.ckpt(seed, "prompt_dt"), "prompt-dt", SECTIONS)
    model = PromptDT(meta["obs_dim"], meta["act_dim"], cfg.prompt_dt, meta["max_ep_len"])
    load_module(model, tensors, "model")
    return PromptDTAgent(model.to(device).eval(), Normalizer.from_state_dict(tensors, "obs"), meta)


AGENT = AgentSpec("prompt-dt", sections=SECTIONS, stages=(("train", train),), load=load, method=lambda cfg: "prompt-dt")
