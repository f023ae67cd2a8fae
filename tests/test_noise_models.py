"""The noise models behind the NoiseModel protocol: the temporal U-Net and the plan transformer agree
on shapes, on the unconditional branch of classifier-free guidance, and on what the config builds."""

from __future__ import annotations

import pytest
import torch

from metadiffuser.cli import main
from metadiffuser.config import with_overrides
from metadiffuser.diffusion.process import GaussianDiffusion
from metadiffuser.diffusion.train import build_noise_model, first_state_mask, loss_weights
from metadiffuser.nn import PlanTransformer, TemporalUnet
from metadiffuser.presets import make_config

H, D, E = 8, 5, 6


def _models() -> list[torch.nn.Module]:
    torch.manual_seed(0)
    unet = TemporalUnet(H, D, E, dim=8, dim_mults=(1, 2))
    tf = PlanTransformer(H, D, E, width=16, depth=2, heads=4)
    with torch.no_grad():  # leave adaLN-Zero's identity start, so that every input reaches the output
        for p in tf.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return [unet, tf]


def _inputs(B: int = 3):
    g = torch.Generator().manual_seed(1)
    return torch.randn(B, H, D, generator=g), torch.tensor([0, 3, 9]), torch.randn(B, E, generator=g)


@pytest.mark.parametrize("i", [0, 1], ids=["unet", "transformer"])
def test_a_masked_context_is_the_unconditional_branch(i):
    model = _models()[i].eval()
    x, k, z = _inputs()
    out = model(x, k, z)
    assert out.shape == x.shape
    uncond = model(x, k, None)
    mask = torch.tensor([1.0, 0.0, 1.0])
    mixed = model(x, k, z, mask)
    torch.testing.assert_close(mixed[1], uncond[1])
    torch.testing.assert_close(mixed[[0, 2]], out[[0, 2]])
    assert not torch.allclose(out, uncond)  # the context changes the output
    assert not torch.allclose(model(x, k + 1, z), out)  # and so does the diffusion step


@pytest.mark.parametrize("i", [0, 1], ids=["unet", "transformer"])
def test_bad_shapes_are_refused_with_the_expected_ones(i):
    model = _models()[i]
    x, k, z = _inputs()
    with pytest.raises(ValueError, match=rf"\[B, {H}, {D}\]"):
        model(x[:, :-1], k, z)
    with pytest.raises(ValueError, match=rf"context must have shape \[3, {E}\]"):
        model(x, k, z[:, :-1])


def test_the_untrained_transformer_predicts_zeros_and_learns():
    """adaLN-Zero: every block starts as the identity and the output layer at zero; a few steps of
    the diffusion loss on fixed plans lower it."""
    torch.manual_seed(0)
    model = PlanTransformer(H, D, E, width=16, depth=2, heads=2)
    x, k, z = _inputs()
    assert torch.count_nonzero(model(x, k, z)) == 0
    diffusion = GaussianDiffusion(10, "cosine", False)
    mask, weights = first_state_mask(H, 3, 2), loss_weights(H, 3, 2, 10.0)
    keep = torch.ones(3)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for step in range(60):
        loss = diffusion.loss(model, x, z, keep, mask, weights, generator=torch.Generator().manual_seed(step))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert sum(losses[-10:]) < 0.5 * sum(losses[:10])


def test_the_config_builds_its_network_and_keeps_old_hashes():
    cfg = with_overrides(make_config("ant-dir", "cpu"), {"diffusion.network": "unet"})
    assert isinstance(build_noise_model(cfg.diffusion, 27, 8, 64), TemporalUnet)
    assert "network" not in cfg.section("diffusion")  # at its neutral value: hashes from before the field stay
    # a U-Net run's hash ignores the transformer's own fields
    assert with_overrides(cfg, {"diffusion.tf_width": 256}).section_hash("diffusion") == cfg.section_hash("diffusion")
    tf_cfg = with_overrides(cfg, {"diffusion.network": "transformer", "diffusion.tf_width": 32, "diffusion.tf_heads": 2})
    assert tf_cfg.section_hash("diffusion") != cfg.section_hash("diffusion")
    assert with_overrides(tf_cfg, {"diffusion.tf_width": 64}).section_hash("diffusion") != tf_cfg.section_hash("diffusion")
    model = build_noise_model(tf_cfg.diffusion, 27, 8, 64)
    assert isinstance(model, PlanTransformer) and model.horizon == 32 and model.transition_dim == 35
    with pytest.raises(ValueError, match="width 30 must be divisible by its 4 heads"):
        PlanTransformer(H, D, E, width=30, heads=4)


def test_a_run_trains_and_plans_with_the_transformer(tmp_path):
    out = tmp_path / "run"
    flags = ["--diffusion.network", "transformer", "--diffusion.tf-width", "16", "--diffusion.tf-depth", "1", "--diffusion.tf-heads", "2"]
    assert main(["run", "--preset", "quick", "--out", str(out), "--quiet", "--eval.warm_starts", "expert", *flags]) == 0
    assert (out / "results.json").exists()
    assert '"network": "transformer"' in (out / "seed_0" / "diffusion.json").read_text()
