"""Prompt-DT: returns-to-go, window layout shared by training and the policy, causality, padding,
the return-to-go update at test time, and a tiny model learning to follow its prompt."""

import dataclasses

import numpy as np
import pytest
import torch

from metadiffuser.baselines.prompt_dt import PromptDT, PromptDTPolicy, Segments, prompt_dt_loss, returns_to_go, train_prompt_dt
from metadiffuser.config import PromptDTConfig
from metadiffuser.data.episodes import Episode, TaskDataset
from metadiffuser.data.normalizer import Normalizer
from metadiffuser.envs.base import Task
from metadiffuser.resume import TrainRuntime

CFG = PromptDTConfig(embed_dim=16, n_layer=2, n_head=2, context=4, prompt_len=2, dropout=0.0)


def _episode(T: int, rng: np.random.Generator, action: float | None = None) -> Episode:
    a = rng.uniform(-1, 1, (T, 1)) if action is None else np.full((T, 1), action)
    return Episode(rng.normal(size=(T + 1, 2)), a, rng.normal(size=T), np.zeros(T, bool), np.zeros(T, bool))


def _datasets(rng, lengths=((6, 3), (5,))):
    return [TaskDataset(Task("toy", i, np.zeros(1)), "expert", [_episode(T, rng) for T in ls]) for i, ls in enumerate(lengths)]


IDENTITY = Normalizer(np.zeros(2), np.ones(2))


def test_returns_to_go_closed_form():
    r = np.array([1.0, -2.0, 3.0, 0.5])
    assert np.allclose(returns_to_go(r), [2.5, 1.5, 3.5, 0.5])


def test_windows_are_right_aligned_and_padded_on_the_left():
    rng = np.random.default_rng(0)
    ds = _datasets(rng)
    seg = Segments.from_datasets(ds, IDENTITY, return_scale=2.0)
    ep = ds[0].episodes[1]  # 3 steps, in padded row 1
    w = seg.window(torch.tensor([1]), torch.tensor([0]), 4)
    assert w["valid"].tolist() == [[False, True, True, True]]
    assert torch.allclose(w["s"][0, 1:], torch.from_numpy(ep.observations[:3]).float())
    assert torch.allclose(w["rtg"][0, 1:], torch.from_numpy(returns_to_go(ep.rewards) / 2.0))
    assert w["t"][0].tolist() == [0, 0, 1, 2] and w["s"][0, 0].abs().sum() == 0
    full = seg.window(torch.tensor([0]), torch.tensor([2]), 4)  # steps 2..5 of the 6-step episode
    assert full["valid"].all() and full["t"][0].tolist() == [2, 3, 4, 5]
    # prompts always fit whole
    p = seg.sample(torch.tensor([0, 0, 1, 1]), 2, torch.Generator().manual_seed(0), full=True)
    assert p["valid"].all()
    with pytest.raises(ValueError, match="no episodes"):
        seg.sample(torch.tensor([5]), 2, torch.Generator())


def _inputs(B=3, seed=0):
    g = torch.Generator().manual_seed(seed)

    def seg(n):
        return {
            "s": torch.randn(B, n, 2, generator=g),
            "a": torch.randn(B, n, 1, generator=g).clamp(-1, 1),
            "rtg": torch.randn(B, n, generator=g),
            "t": torch.arange(n).expand(B, n),
            "valid": torch.ones(B, n, dtype=torch.bool),
        }

    return seg(CFG.prompt_len), seg(CFG.context)


def test_causal_and_padding_invariant():
    torch.manual_seed(0)
    model = PromptDT(2, 1, CFG, max_ep_len=10).eval()
    prompt, window = _inputs()
    base = model(prompt, window)
    assert base.shape == (3, CFG.context, 1) and base.abs().max() <= 1
    # changing step 2's action and step 3 changes nothing before them (a_t is after s_t)
    later = {k: v.clone() for k, v in window.items()}
    later["a"][:, 2:] += 1.0
    later["s"][:, 3] += 1.0
    assert torch.allclose(model(prompt, later)[:, :3], base[:, :3], atol=1e-6)
    assert not torch.allclose(model(prompt, later)[:, 3], base[:, 3])
    # padded steps are invisible: whatever they hold, the valid steps' predictions are the same
    pad = {k: v.clone() for k, v in window.items()}
    pad["valid"][:, :2] = False
    other = {k: v.clone() for k, v in pad.items()}
    other["s"][:, :2] = 7.0
    other["rtg"][:, :2] = -3.0
    assert torch.allclose(model(prompt, pad)[:, 2:], model(prompt, other)[:, 2:], atol=1e-6)
    # the prompt matters
    prompt2 = {k: v.clone() for k, v in prompt.items()}
    prompt2["s"] += 1.0
    assert not torch.allclose(model(prompt2, window), base)
    with pytest.raises(ValueError, match="window states must be"):
        model(prompt, {**window, "s": window["s"][:, :2]})


def test_policy_feeds_the_training_layout_and_updates_return_to_go():
    torch.manual_seed(0)
    model = PromptDT(2, 1, CFG, max_ep_len=10).eval()
    prompt, _ = _inputs(B=2)
    pol = PromptDTPolicy(model, IDENTITY, prompt, target_return=4.0, return_scale=2.0)
    rng = np.random.default_rng(1)
    obs_hist, rewards = [], []
    for t in range(6):
        obs = rng.normal(size=(2, 2)).astype(np.float32)
        obs_hist.append(obs)
        a = pol(obs, np.arange(2))
        w = pol._window(torch.arange(2))
        n_valid = min(t + 1, CFG.context)
        assert w["valid"][0].sum() == n_valid and w["valid"][0, -n_valid:].all()
        assert np.allclose(w["s"][:, -1].numpy(), obs)
        # the action returned is the model's prediction at the last state of that window
        assert np.allclose(a, model(prompt, w)[:, -1].detach().numpy(), atol=1e-6)
        r = rng.normal(size=2)
        rewards.append(r)
        pol.observe(r, np.arange(2))
    expect = 4.0 / 2.0 - np.sum(rewards[:5], axis=0) / 2.0  # rtg at step 5 after five rewards
    assert np.allclose(pol.rtg[:, 5].numpy(), expect, atol=1e-6)
    assert pol.t.tolist() == [6, 6]


def test_learns_to_follow_its_prompt():
    """Two tasks whose expert actions are +0.8 and -0.8 everywhere: only the prompt says which."""
    rng = np.random.default_rng(0)
    ds = [TaskDataset(Task("toy", i, np.zeros(1)), "expert", [_episode(8, rng, action=0.8 * (1 - 2 * i)) for _ in range(6)]) for i in range(2)]
    seg = Segments.from_datasets(ds, IDENTITY, return_scale=10.0)
    cfg = dataclasses.replace(CFG, steps=150, batch_size=16, lr=3e-3, warmup_steps=10)
    torch.manual_seed(0)
    model = train_prompt_dt(cfg, seg, 2, PromptDT(2, 1, cfg, 8), TrainRuntime(torch.Generator().manual_seed(0), torch.device("cpu"), progress=False))
    g = torch.Generator().manual_seed(1)
    prompt = seg.sample(torch.tensor([0, 1]), cfg.prompt_len, g, full=True)
    window = seg.sample(torch.tensor([0, 1]), cfg.context, g)
    pred = model(prompt, window)[:, -1, 0]
    assert pred[0] > 0.5 and pred[1] < -0.5
    assert prompt_dt_loss(model, prompt, window) < 0.05
