"""The CORRO-style encoder: InfoNCE against a closed form, negatives never from the anchor's own
task and sharing its (s, a), the encoder's interface, and that contrastive training separates
tasks that differ only in reward."""

import math

import pytest
import torch

from metadiffuser.context.corro import CorroEncoder, PooledCVAE, RelabelModel, corro_losses, info_nce, other_tasks
from metadiffuser.context.models import ContextModel, hidden_window_columns
from metadiffuser.context.pretrain import CONTRASTIVE, pretrain_context
from metadiffuser.data.prepare import Ragged
from metadiffuser.resume import TrainRuntime


def test_info_nce_closed_form():
    a = torch.tensor([[1.0, 0.0]])
    pos = torch.tensor([[1.0, 0.0]])
    neg = torch.tensor([[[0.0, 1.0], [-1.0, 0.0]]])
    logits = torch.tensor([1.0, 0.0, -1.0]) / 0.5
    want = -(logits[0] - torch.logsumexp(logits, 0))
    assert math.isclose(float(info_nce(a, pos, neg, 0.5)), float(want), rel_tol=1e-6)


def test_other_tasks_never_the_own_and_cover_the_rest():
    tasks = torch.arange(5).repeat(200)
    o = other_tasks(tasks, 5, 16, torch.Generator().manual_seed(0))
    assert o.shape == (1000, 16) and not (o == tasks[:, None]).any()
    assert set(o[tasks == 2].unique().tolist()) == {0, 1, 3, 4}


def test_negatives_share_the_anchors_state_action():
    torch.manual_seed(0)
    enc, rel = CorroEncoder(7, 2, 8, 16), RelabelModel(2, 2, 3, 16)
    captured = {}
    orig = enc.embed

    def spy(x):
        if x.dim() == 3:
            captured["neg"] = x
        return orig(x)

    enc.embed = spy
    tr = torch.randn(4, 3, 7)
    out = corro_losses(enc, rel, torch.tensor([0, 1, 2, 0]), tr, 3, 5, 0.1, torch.Generator().manual_seed(0))
    neg = captured["neg"]
    assert neg.shape == (4, 5, 7)
    assert torch.equal(neg[..., :4], tr[:, :1, :4].expand(-1, 5, -1))  # same (s, a) as the anchor
    assert out["nce"] > 0 and out["relabel"] > 0
    corro_losses(enc, rel, torch.tensor([0, 1, 2, 0]), tr, 3, 5, 0.1, torch.Generator().manual_seed(0), negatives_of="positive")
    assert torch.equal(captured["neg"][..., :4], tr[:, 1:2, :4].expand(-1, 5, -1))  # the positive's (s, a)
    with pytest.raises(ValueError, match="negatives_of 'both'"):
        corro_losses(enc, rel, torch.tensor([0, 1, 2, 0]), tr, 3, 5, 0.1, torch.Generator(), negatives_of="both")


def _spy_embed(enc: CorroEncoder) -> list[torch.Tensor]:
    """Every batch the encoder embeds, in call order (anchor, positive, negatives)."""
    seen: list[torch.Tensor] = []
    orig = enc.embed

    def spy(x):
        seen.append(x)
        return orig(x)

    enc.embed = spy  # type: ignore[method-assign]
    return seen


def test_cvae_negatives_share_the_anchor_set_and_one_latent_per_set():
    """Sets of 3: anchor = rows 0-2, positive = rows 3-5; each negative set keeps the anchor set's
    (s, a), and its (r, s') come from one prior latent: decoding the set with any one member's
    latent reproduces the whole set only if they share it (checked through a decoder that returns
    the latent itself)."""
    torch.manual_seed(0)
    o, a, m, n = 2, 2, 3, 4
    enc, cvae = CorroEncoder(2 * o + a + 1, 1, 8, 16), PooledCVAE(o, a, hidden=16, latent=1 + o)
    cvae.decode = lambda s, act, z: (z[..., 0], s + z[..., 1:])  # type: ignore[method-assign]
    seen = _spy_embed(enc)
    tr = torch.randn(5, 2 * m, 2 * o + a + 1)
    out = corro_losses(enc, cvae, torch.tensor([0, 1, 2, 0, 1]), tr, 3, n, 0.1, torch.Generator().manual_seed(0), set_size=m)
    q, k, neg = seen
    assert torch.equal(q, tr[:, :m]) and torch.equal(k, tr[:, m : 2 * m])
    assert neg.shape == (5, n, m, 2 * o + a + 1)
    assert torch.equal(neg[..., : o + a], tr[:, None, :m, : o + a].expand(-1, n, -1, -1))
    r_neg = neg[..., o + a]
    assert torch.equal(r_neg, r_neg[:, :, :1].expand(-1, -1, m))  # one latent (here: one reward) per set
    assert not torch.equal(r_neg[:, 0], r_neg[:, 1])  # a fresh latent per negative
    assert out["nce"] > 0 and torch.isfinite(out["relabel"])


def test_pooled_anchors_are_other_rows_relabelled_under_the_own_task():
    torch.manual_seed(0)
    o, a = 2, 2
    enc, rel = CorroEncoder(2 * o + a + 1, 1, 8, 16), RelabelModel(o, a, 4, 16)
    seen = _spy_embed(enc)
    tr, tasks = torch.randn(6, 2, 2 * o + a + 1), torch.tensor([0, 1, 2, 3, 0, 1])
    corro_losses(enc, rel, tasks, tr, 4, 3, 0.1, torch.Generator().manual_seed(0), anchor="pooled")
    q = seen[0]
    src = torch.randperm(6, generator=torch.Generator().manual_seed(0))  # the loss's first draw
    assert torch.equal(q[:, : o + a], tr[src, 0, : o + a])
    with torch.no_grad():
        r, s2 = rel(q[:, :o], q[:, o : o + a], tasks)
    assert torch.allclose(q[:, o + a], r) and torch.allclose(q[:, o + a + 1 :], s2)
    with pytest.raises(ValueError, match="task-model relabeller"):
        corro_losses(enc, PooledCVAE(o, a), tasks, tr, 4, 3, 0.1, torch.Generator(), anchor="pooled")
    with pytest.raises(ValueError, match="at least 4 per task"):
        corro_losses(enc, rel, tasks, tr, 4, 3, 0.1, torch.Generator(), set_size=2)


def test_hidden_columns_are_zeroed_in_every_row_the_contrastive_loss_embeds():
    """context.hidden_obs with CORRO's encoder: the anchor, positive and negatives it embeds carry 0
    in s[1] and s'[1], so moving those columns of the data leaves the anchor and positive it sees
    as they were (the relabeller, which still reads them, makes the negatives)."""
    torch.manual_seed(0)
    o, a = 2, 2
    cols = hidden_window_columns((1,), o, a)
    enc, rel = CorroEncoder(2 * o + a + 1, 1, 8, 16), RelabelModel(o, a, 4, 16)
    tr, tasks = torch.randn(6, 2, 2 * o + a + 1), torch.tensor([0, 1, 2, 3, 0, 1])

    def embedded(x: torch.Tensor, hidden: torch.Tensor | None = cols) -> list[torch.Tensor]:
        seen = _spy_embed(enc)
        corro_losses(enc, rel, tasks, x, 4, 3, 0.1, torch.Generator().manual_seed(0), hidden_columns=hidden)
        del enc.embed  # the spy; the class method again
        return seen

    base = embedded(tr)
    assert len(base) == 3 and all(torch.equal(x[..., cols], torch.zeros_like(x[..., cols])) for x in base)
    moved = tr.clone()
    moved[..., cols] += 3.0
    q, k, _ = embedded(moved)
    assert torch.equal(q, base[0]) and torch.equal(k, base[1])
    q_open = embedded(moved, None)[0]
    assert torch.equal(q_open, moved[:, 0]) and not torch.equal(q_open, base[0])


def test_cvae_kl_closed_form():
    """At mean 0, log-variance 0 the KL term is 0: the loss is the reconstruction error alone."""
    cvae = PooledCVAE(2, 1, hidden=8, latent=3)
    for p in cvae.enc.parameters():
        torch.nn.init.zeros_(p)
    s, act, r, s2 = torch.randn(10, 2), torch.randn(10, 1), torch.randn(10), torch.randn(10, 2)
    g = torch.Generator().manual_seed(0)
    z = torch.randn((10, 3), generator=torch.Generator().manual_seed(0))
    r_hat, s_hat = cvae.decode(s, act, z)
    want = (r_hat - r).pow(2).mean() + (s_hat - s2).pow(2).mean()
    assert torch.allclose(cvae.loss(s, act, r, s2, g), want, atol=1e-6)


def test_encoder_interface_and_unit_norm():
    model = ContextModel(2, 2, h=3, z_dim=8, enc_hidden=16, model_hidden=16, encoder=CorroEncoder)
    z = model.encode(torch.randn(5, 4, 3, 7))
    assert z.shape == (5, 8) and torch.allclose(z.norm(dim=-1), torch.ones(5), atol=1e-5)


def test_contrastive_training_separates_reward_tasks(reward_shift_tasks, train_on_reward_shift_tasks):
    """Tasks with the same dynamics and reward r = s'_x + c_i: z must tell them apart."""
    trans, wins = reward_shift_tasks
    cfg, _, z = train_on_reward_shift_tasks("corro", CorroEncoder, CONTRASTIVE)
    rt = TrainRuntime(torch.Generator().manual_seed(1), torch.device("cpu"), progress=False)
    sim = z @ z.T
    same = torch.stack([sim[2 * t, 2 * t + 1] for t in range(4)]).mean()
    other = torch.stack([sim[2 * t, 2 * u] for t in range(4) for u in range(4) if t != u]).mean()
    assert same > 0.9 and other < 0.5
    with pytest.raises(ValueError, match="needs a CorroEncoder"):  # InfoNCE needs per-transition embeddings
        pretrain_context(cfg, Ragged.from_list(wins), Ragged.from_list(trans), 2, 2, rt, objective=CONTRASTIVE)


def test_cvae_negatives_with_the_default_pooled_anchors_fail_before_training():
    """Pooled anchors (the default) are relabelled under their own task, which CORRO's CVAE cannot
    do: the configuration is refused when the modules are built, naming the setting that fixes it."""
    from metadiffuser.config import ContextConfig

    assert CONTRASTIVE.modules is not None
    with pytest.raises(ValueError, match="corro-anchor real"):
        CONTRASTIVE.modules(ContextConfig(encoder="corro", corro_relabel="cvae"), 2, 2, 4)
    assert isinstance(CONTRASTIVE.modules(ContextConfig(encoder="corro", corro_relabel="cvae", corro_anchor="real"), 2, 2, 4)["relabel"], PooledCVAE)
