"""Prompt-DT (Xu et al. 2022), the paper's transformer baseline.

A causal transformer over (return-to-go, state, action) tokens of the last `context` steps,
with a *prompt* prepended: a segment of `prompt_len` steps of the same task taken from stored
trajectories. The prompt is the only task information it gets, so at meta-test time it comes
from the test task's warm-start data (expert, medium or random: the paper's Table 2).

As in the original: trained on the training tasks' expert trajectories with prompts cut from
them, deterministic tanh action head, MSE loss, returns-to-go divided by a fixed scale, target
return at test time a fixed number (here the best training-task expert return). Unlike the
original, states are normalised with training-task statistics only (the original pools the
test tasks' data into its normaliser, a leak).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch
from torch import nn

from metadiffuser.config import PromptDTConfig
from metadiffuser.data.episodes import TaskDataset
from metadiffuser.data.normalizer import Normalizer
from metadiffuser.nn.gpt import CausalTransformer
from metadiffuser.resume import TrainRuntime


@dataclass
class Segments:
    """Episodes padded to a common length, so a batch of segments is one gather.

    s [E, L, obs], a [E, L, act], rtg [E, L] (scaled returns-to-go), length [E], task [E]."""

    s: torch.Tensor
    a: torch.Tensor
    rtg: torch.Tensor
    length: torch.Tensor
    task: torch.Tensor

    @classmethod
    def from_datasets(cls, datasets: list[TaskDataset], obs_norm: Normalizer, return_scale: float) -> Segments:
        eps = [(i, e) for i, ds in enumerate(datasets) for e in ds.episodes]
        L = max(len(e) for _, e in eps)
        o, a = eps[0][1].observations.shape[1], eps[0][1].actions.shape[1]
        s, act, rtg = np.zeros((len(eps), L, o), np.float32), np.zeros((len(eps), L, a), np.float32), np.zeros((len(eps), L), np.float32)
        for k, (_, e) in enumerate(eps):
            T = len(e)
            s[k, :T] = obs_norm.normalize(e.observations[:-1])
            act[k, :T] = e.actions
            rtg[k, :T] = returns_to_go(e.rewards) / return_scale
        length = torch.tensor([len(e) for _, e in eps])
        return cls(torch.from_numpy(s), torch.from_numpy(act), torch.from_numpy(rtg), length, torch.tensor([i for i, _ in eps]))

    def episodes_of(self, task: int) -> torch.Tensor:
        return torch.nonzero(self.task == task).squeeze(1)

    @cached_property
    def _by_task(self) -> dict[int, torch.Tensor]:
        """Each task's episode indices, found once (a `nonzero` per drawn segment was slow)."""
        return {int(t): self.episodes_of(int(t)) for t in torch.unique(self.task)}

    def window(self, ep: torch.Tensor, start: torch.Tensor, n: int) -> dict[str, torch.Tensor]:
        """Right-aligned windows of up to n steps from `start` (left-padded where the episode
        ends first, the layout the policy uses at the start of an episode)."""
        n_valid = torch.minimum(self.length[ep] - start, torch.tensor(n)).clamp(min=1)
        return right_aligned(self.s, self.a, self.rtg, ep, start + n_valid - 1, n_valid, n)

    def sample(self, tasks: torch.Tensor, n: int, generator: torch.Generator, full: bool = False) -> dict[str, torch.Tensor]:
        """One window per listed task from a random episode of it; `full`: start so that all n
        steps fit (prompts), else anywhere in the episode (training windows, as DT samples)."""
        ep = torch.stack([self._random_episode(int(t), generator) for t in tasks])
        span = (self.length[ep] - n + 1).clamp(min=1) if full else self.length[ep]
        start = (torch.rand(len(ep), generator=generator) * span).long()
        return self.window(ep, start, n)

    def _random_episode(self, task: int, generator: torch.Generator) -> torch.Tensor:
        eps = self._by_task.get(task)
        if eps is None or len(eps) == 0:
            raise ValueError(f"task {task} has no episodes to cut segments from")
        return eps[int(torch.randint(0, len(eps), (1,), generator=generator))]


def right_aligned(s: torch.Tensor, a: torch.Tensor, rtg: torch.Tensor, rows: torch.Tensor, last: torch.Tensor, n_valid: torch.Tensor, n: int) -> dict[str, torch.Tensor]:
    """n-slot windows of rows `rows` ending at step `last`, their `n_valid` steps right-aligned
    and the slots before them zero: the one layout shared by training segments and the policy's
    running context (a mismatch between the two would be a silent train/test skew)."""
    j = torch.arange(n)[None, :]
    valid = j >= (n - n_valid[:, None])
    t = torch.where(valid, last[:, None] - (n - 1) + j, torch.zeros((), dtype=torch.long))
    e = rows[:, None].expand_as(t)
    m = valid.float()
    return {"s": s[e, t] * m[..., None], "a": a[e, t] * m[..., None], "rtg": rtg[e, t] * m, "t": t, "valid": valid}


def returns_to_go(rewards: np.ndarray) -> np.ndarray:
    """rtg_t = sum_{t' >= t} r_t' (undiscounted, as DT)."""
    return np.cumsum(rewards[::-1])[::-1].astype(np.float32)


class PromptDT(nn.Module):
    """(prompt, window) -> predicted actions [B, K, act_dim] at every state token of the window."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: PromptDTConfig, max_ep_len: int):
        super().__init__()
        d = cfg.embed_dim
        self.obs_dim, self.act_dim, self.context, self.prompt_len = obs_dim, act_dim, cfg.context, cfg.prompt_len
        self.max_ep_len = max_ep_len

        def embeddings() -> nn.ModuleDict:
            return nn.ModuleDict(
                {"t": nn.Embedding(max_ep_len, d), "rtg": nn.Linear(1, d), "s": nn.Linear(obs_dim, d), "a": nn.Linear(act_dim, d)}
            )

        self.embed, self.prompt_embed = embeddings(), embeddings()
        self.embed_ln = nn.LayerNorm(d)
        self.transformer = CausalTransformer(d, cfg.n_layer, cfg.n_head, 3 * (cfg.context + cfg.prompt_len), cfg.dropout)
        self.action_head = nn.Sequential(nn.Linear(d, act_dim), nn.Tanh())

    def _tokens(self, emb: nn.ModuleDict, seg: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        t = emb["t"](seg["t"].clamp(max=self.max_ep_len - 1))
        parts = [emb["rtg"](seg["rtg"][..., None]) + t, emb["s"](seg["s"]) + t, emb["a"](seg["a"]) + t]
        B, K = seg["s"].shape[:2]
        tokens = torch.stack(parts, dim=2).reshape(B, 3 * K, -1)  # (R_1, s_1, a_1, R_2, ...)
        return tokens, seg["valid"].repeat_interleave(3, dim=1)

    def forward(self, prompt: dict[str, torch.Tensor], window: dict[str, torch.Tensor]) -> torch.Tensor:
        for name, seg, n in (("prompt", prompt, self.prompt_len), ("window", window, self.context)):
            if seg["s"].dim() != 3 or seg["s"].shape[1:] != (n, self.obs_dim):
                raise ValueError(f"Prompt-DT {name} states must be [B, {n}, {self.obs_dim}], got {tuple(seg['s'].shape)}")
        p_tok, p_valid = self._tokens(self.prompt_embed, prompt)
        w_tok, w_valid = self._tokens(self.embed, window)
        h = self.transformer(self.embed_ln(torch.cat([p_tok, w_tok], 1)), torch.cat([p_valid, w_valid], 1))
        state_tokens = h[:, p_tok.shape[1] + 1 :: 3]  # the s_t token predicts a_t
        return self.action_head(state_tokens)


def prompt_dt_loss(model: PromptDT, prompt: dict, window: dict) -> torch.Tensor:
    pred = model(prompt, window)
    m = window["valid"].float()[..., None]
    return ((pred - window["a"]).pow(2) * m).sum() / (m.sum() * pred.shape[-1])


def _to(seg: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device) for k, v in seg.items()}


def train_prompt_dt(
    cfg: PromptDTConfig,
    segments: Segments,
    n_tasks: int,
    model: PromptDT,
    rt: TrainRuntime,
) -> PromptDT:
    """AdamW with linear warm-up (the lr follows from the step, so a resumed run matches)."""
    generator, device = rt.generator, rt.device
    model = model.to(device).train()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    state = rt.state({"model": model}, {"opt": opt})

    def step_fn(step: int) -> dict[str, torch.Tensor]:
        for g in opt.param_groups:
            g["lr"] = cfg.lr * min(1.0, (step + 1) / max(cfg.warmup_steps, 1))
        tasks = torch.randint(0, n_tasks, (cfg.batch_size,), generator=generator)
        prompt = segments.sample(tasks, cfg.prompt_len, generator, full=True)
        window = segments.sample(tasks, cfg.context, generator)
        loss = prompt_dt_loss(model, _to(prompt, device), _to(window, device))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 0.25)
        opt.step()
        return {"action_loss": loss.detach()}

    rt.loop("train prompt-dt", cfg.steps, step_fn, state, "prompt_dt")
    return model.eval()


class PromptDTPolicy:
    """A BatchPolicy (see evaluation.rollout) over parallel episodes: each env keeps its
    history, and `observe` turns the rewards it receives into the next return-to-go."""

    def __init__(self, model: PromptDT, obs_norm: Normalizer, prompts: dict[str, torch.Tensor], target_return: float, return_scale: float):
        self.model, self.obs_norm, self.prompts = model, obs_norm, prompts
        self.device = next(model.parameters()).device
        n, L = prompts["s"].shape[0], model.max_ep_len
        self.s = torch.zeros(n, L, model.obs_dim)
        self.a = torch.zeros(n, L, model.act_dim)
        self.rtg = torch.full((n, L), target_return / return_scale)
        self.t = torch.zeros(n, dtype=torch.long)
        self.return_scale = return_scale

    def _window(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        K = self.model.context
        t = self.t[idx]
        return right_aligned(self.s, self.a, self.rtg, idx, t, torch.clamp(t + 1, max=K), K)

    @torch.no_grad()
    def __call__(self, obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        idx_t = torch.as_tensor(np.asarray(idx), dtype=torch.long)
        t = self.t[idx_t].clamp(max=self.model.max_ep_len - 1)
        self.s[idx_t, t] = torch.from_numpy(self.obs_norm.normalize(np.asarray(obs, dtype=np.float32)).astype(np.float32))
        prompt = {k: v[idx_t] for k, v in self.prompts.items()}
        pred = self.model(_to(prompt, self.device), _to(self._window(idx_t), self.device))[:, -1].cpu()
        self.a[idx_t, t] = pred
        return np.clip(pred.numpy(), -1.0, 1.0)

    def observe(self, rewards: np.ndarray, idx: np.ndarray) -> None:
        idx_t = torch.as_tensor(np.asarray(idx), dtype=torch.long)
        t = self.t[idx_t]
        nxt = (t + 1).clamp(max=self.model.max_ep_len - 1)
        self.rtg[idx_t, nxt] = self.rtg[idx_t, t] - torch.as_tensor(rewards, dtype=torch.float32) / self.return_scale
        self.t[idx_t] = t + 1
