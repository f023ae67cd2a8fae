"""The CORRO-style encoder: InfoNCE against a closed form, negatives never from the anchor's own
task and sharing its (s, a), the encoder's interface, and that contrastive training separates
tasks that differ only in reward."""

import math

import pytest
import torch

from metadiffuser.context.corro import CorroEncoder, RelabelModel, corro_losses, info_nce, other_tasks
from metadiffuser.context.models import ContextModel
from metadiffuser.context.pretrain import pretrain_context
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


def test_encoder_interface_and_unit_norm():
    model = ContextModel(2, 2, h=3, z_dim=8, enc_hidden=16, model_hidden=16, encoder=CorroEncoder)
    z = model.encode(torch.randn(5, 4, 3, 7))
    assert z.shape == (5, 8) and torch.allclose(z.norm(dim=-1), torch.ones(5), atol=1e-5)


def test_contrastive_training_separates_reward_tasks(reward_shift_tasks, train_on_reward_shift_tasks):
    """Tasks with the same dynamics and reward r = s'_x + c_i: z must tell them apart."""
    trans, wins = reward_shift_tasks
    cfg, _, z = train_on_reward_shift_tasks("corro", CorroEncoder, "contrastive")
    rt = TrainRuntime(torch.Generator().manual_seed(1), torch.device("cpu"), progress=False)
    sim = z @ z.T
    same = torch.stack([sim[2 * t, 2 * t + 1] for t in range(4)]).mean()
    other = torch.stack([sim[2 * t, 2 * u] for t in range(4) for u in range(4) if t != u]).mean()
    assert same > 0.9 and other < 0.5
    with pytest.raises(ValueError, match="needs a CorroEncoder"):  # InfoNCE needs per-transition embeddings
        pretrain_context(cfg, Ragged.from_list(wins), Ragged.from_list(trans), 2, 2, rt, objective="contrastive")
