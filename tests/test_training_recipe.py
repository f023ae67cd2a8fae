"""The diffusion trainer's recipe knobs against closed forms: learning-rate schedule, min-SNR weights."""

import math
from dataclasses import replace

import pytest
import torch

from metadiffuser.config import DiffusionConfig, with_overrides
from metadiffuser.diffusion.process import GaussianDiffusion
from metadiffuser.diffusion.train import learning_rate
from metadiffuser.presets import make_config


def test_constant_schedule_is_the_configured_rate():
    cfg = DiffusionConfig(lr=3e-4, steps=100)
    assert [learning_rate(cfg, s) for s in (0, 50, 99)] == [3e-4] * 3


def test_cosine_schedule_warms_up_linearly_then_decays_to_its_final_fraction():
    cfg = DiffusionConfig(lr=1e-3, steps=1001, lr_schedule="cosine", warmup_steps=100, lr_final=0.1)
    assert learning_rate(cfg, 0) == pytest.approx(1e-5)
    assert learning_rate(cfg, 49) == pytest.approx(5e-4)
    assert learning_rate(cfg, 100) == pytest.approx(1e-3)  # the peak, at the end of the warm-up
    mid = 100 + (1000 - 100) // 2
    assert learning_rate(cfg, mid) == pytest.approx(1e-3 * (0.1 + 0.9 * 0.5))  # cos(pi/2) = 0: halfway
    assert learning_rate(cfg, 1000) == pytest.approx(1e-4)  # the last step: lr_final x lr
    decay = [learning_rate(cfg, s) for s in range(100, 1001)]
    assert all(a >= b for a, b in zip(decay, decay[1:]))
    q = 100 + 225
    expected = 1e-3 * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 225 / 900)))
    assert learning_rate(cfg, q) == pytest.approx(expected)


def test_bad_schedule_settings_are_refused_with_their_names():
    with pytest.raises(ValueError, match="lr_final"):
        learning_rate(DiffusionConfig(lr_schedule="cosine", lr_final=1.5), 0)
    with pytest.raises(ValueError, match="learning-rate schedule"):
        learning_rate(replace(DiffusionConfig(), lr_schedule="step"), 0)  # type: ignore[arg-type]


@pytest.mark.parametrize("predict_epsilon", [False, True])
def test_min_snr_weights_match_their_closed_form(predict_epsilon):
    d = GaussianDiffusion(20, "cosine", predict_epsilon)
    ab = torch.cumprod(1 - d.betas.double(), 0)
    snr = ab / (1 - ab)
    w = d.step_weights("min_snr", 5.0).double()
    expected = snr.clamp(max=5.0) / (snr if predict_epsilon else 5.0)
    assert torch.allclose(w, expected, rtol=1e-3)
    assert w.max() <= 1 + 1e-6 and w.min() > 0
    # in epsilon terms both parameterisations weight step k by min(SNR_k, gamma) / SNR_k ...
    eps_terms = w if predict_epsilon else w / snr  # ||x0 - x0_hat||^2 = ||eps - eps_hat||^2 / SNR
    assert torch.allclose(eps_terms / eps_terms.max(), (snr.clamp(max=5.0) / snr) / (snr.clamp(max=5.0) / snr).max(), rtol=1e-3)
    assert torch.equal(d.step_weights("uniform"), torch.ones(20))
    with pytest.raises(ValueError, match="loss weighting"):
        d.step_weights("p2")


def test_step_weights_scale_each_sample_by_its_drawn_step():
    d = GaussianDiffusion(10)
    x0 = torch.randn(64, 4, 3)
    mask = torch.zeros(4, 3)
    weights = torch.ones(4, 3)

    def model(xk, k, z, keep):
        return torch.zeros_like(xk)

    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    base = d.loss(model, x0, None, None, mask, weights, generator=g())
    same = d.loss(model, x0, None, None, mask, weights, generator=g(), step_weights=torch.ones(10))
    half = d.loss(model, x0, None, None, mask, weights, generator=g(), step_weights=torch.full((10,), 0.5))
    assert same.item() == pytest.approx(base.item()) and half.item() == pytest.approx(0.5 * base.item())
    only_k0 = torch.zeros(10)
    only_k0[0] = 1.0
    k = torch.randint(0, 10, (64,), generator=g())  # the loss's own first draw
    picked = d.loss(model, x0, None, None, mask, weights, generator=g(), step_weights=only_k0)
    assert picked.item() == pytest.approx((x0[k == 0].pow(2).sum() / (64 * 12)).item())


def test_recipe_fields_at_their_neutral_values_leave_old_hashes_alone():
    cfg = make_config("ant-dir", "cpu")
    same = with_overrides(cfg, {"diffusion.lr_schedule": "constant", "diffusion.loss_weighting": "uniform"})
    assert same.section_hash("diffusion") == cfg.section_hash("diffusion")
    assert "lr_schedule" not in cfg.section("diffusion")
    other = with_overrides(cfg, {"diffusion.lr_schedule": "cosine"})
    assert other.section_hash("diffusion") != cfg.section_hash("diffusion")


def test_raw_weights_take_the_planners_prefix():
    """--eval.weights raw plans with a snapshot's raw iterate under the `ema` prefix the planner
    reads; everything else in the file (normalisers, J's model) stays; EMA leaves it untouched."""
    from pathlib import Path

    from metadiffuser.methods.planner_agent import planning_weights

    one, two, three = torch.ones(1), 2 * torch.ones(1), 3 * torch.ones(1)
    tensors = {"ema.w": one, "raw.w": two, "norm.obs.mean": three}
    assert planning_weights(tensors, "ema", Path("x")) is tensors
    assert planning_weights(tensors, "raw", Path("x")) == {"ema.w": two, "norm.obs.mean": three}
    with pytest.raises(ValueError, match="holds no raw weights"):
        planning_weights({"ema.w": one}, "raw", Path("x"))


def test_a_snapshot_counts_as_evaluated_only_for_the_seeds_its_results_hold(tmp_path):
    """The training-cost benchmark's --cached reads snapshots back per seed: the shared tag holds the first
    seed evaluated under it, so another seed's snapshot at that step is not evaluated yet."""
    import json

    from metadiffuser.diagnostics import snapshot_records

    (tmp_path / "results-step500-ddim10.json").write_text(json.dumps([{"seed": 0, "mean_return": 1.0}]))
    assert snapshot_records(tmp_path, 0, 500, "ddim10") == [{"seed": 0, "mean_return": 1.0}]
    assert snapshot_records(tmp_path, 1, 500, "ddim10") == []
    assert snapshot_records(tmp_path, 0, 500, "") == [] and snapshot_records(tmp_path, 0, 1000, "ddim10") == []
    (tmp_path / "results-step500-ddim10-seed1.json").write_text(json.dumps([{"seed": 1, "mean_return": 2.0}]))
    assert snapshot_records(tmp_path, 1, 500, "ddim10") == [{"seed": 1, "mean_return": 2.0}]


@pytest.mark.parametrize("env", ["cheetah-vel", "cheetah-dir"])
def test_sixteen_step_mujoco_plans_take_the_short_plan_recipe(env):
    d = make_config(env, "cpu").diffusion
    assert d.horizon == 16
    assert (d.dim_mults, d.steps, d.lr, d.lr_schedule, d.warmup_steps) == ((1, 2), 20_000, 1e-3, "cosine", 500)


@pytest.mark.parametrize("env", ["ant-dir", "hopper-param", "walker-param", "ant-dir-pearl"])
def test_longer_mujoco_plans_take_the_plan_transformer(env):
    d = make_config(env, "cpu").diffusion
    assert d.horizon == 32
    assert (d.network, d.tf_width, d.tf_depth, d.tf_heads) == ("transformer", 64, 4, 4)
    assert (d.steps, d.lr, d.lr_schedule, d.batch_size) == (15_000, 5e-4, "constant", 64)


def test_the_unet_recipe_of_the_published_long_plan_tables_keeps_its_hash():
    """The H = 32 tables published before the transformer preset ran the three-level U-Net for 30k steps:
    `--diffusion.network unet --diffusion.steps 30000` gives that config, and its hash, again."""
    cfg = make_config("ant-dir", "cpu")
    unet = with_overrides(cfg, {"diffusion.network": "unet", "diffusion.steps": 30_000})
    assert unet.section_hash("data", "context", "diffusion") == "f95bc05835a25f5a"  # runs/tc/ant-dir/preset's, as trained
    assert (unet.diffusion.dim_mults, unet.diffusion.dim) == ((1, 2, 4), 32)


def test_the_short_plan_recipe_leaves_point_robot_and_metaworld_alone():
    assert make_config("point-robot", "cpu").diffusion.lr_schedule == "constant"
    mw = make_config("metaworld-push", "cpu").diffusion
    assert (mw.dim_mults, mw.lr_schedule) == ((1, 2, 4), "constant")


class _Scalars:
    """A stand-in TensorBoard writer that keeps what a training loop logs."""

    def __init__(self):
        self.values: dict[str, list[tuple[int, float]]] = {}

    def add_scalar(self, tag, value, step):
        self.values.setdefault(tag, []).append((step, float(value)))


def test_the_cvae_planner_follows_the_diffusion_models_learning_rate_schedule():
    """CVAE-Planner trains on the diffusion config's batch, steps and lr, so a cosine preset must
    reach its generator too: warm-up from lr / warmup_steps, the peak, then lr_final x lr."""
    import numpy as np

    from metadiffuser.baselines.cvae import train_cvae
    from metadiffuser.data.prepare import Ragged
    from metadiffuser.resume import TrainRuntime

    rng = np.random.default_rng(0)
    plans = Ragged.from_list([rng.standard_normal((20, 4, 4)).astype(np.float32) for _ in range(2)])
    d = replace(make_config("point-robot", "quick").diffusion, horizon=4, steps=40, batch_size=8, lr=2e-3, generator="cvae", cvae_hidden=16)
    d = replace(d, lr_schedule="cosine", warmup_steps=4, lr_final=0.1)
    writer = _Scalars()
    train_cvae(d, plans, torch.zeros(2, 3, 8), 2, 2, TrainRuntime(torch.Generator().manual_seed(0), torch.device("cpu"), writer=writer, progress=False))
    lrs = dict(writer.values["cvae/lr"])
    assert lrs, "the CVAE logged no learning rate"
    for step, lr in lrs.items():
        assert lr == pytest.approx(learning_rate(d, step))
    assert lrs[max(lrs)] == pytest.approx(2e-4, rel=0.05)


def test_a_carried_cost_row_names_the_table_that_measured_it_once():
    """bench/training/cost.py --previous chains tables: each regeneration must credit a carried row to
    the oldest table that holds it, not to every table that carried it on."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / "training" / "cost.py"
    spec = importlib.util.spec_from_file_location("bench_cost", path)
    assert spec is not None and spec.loader is not None
    cost = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cost)
    older = "Rows of a seed 0, b seed 0 are carried from the earlier table (`cmd2`; Code 2222). Rows of b are carried from the earlier table (`cmd1`; Code 1111)."
    sources = [(["a seed 0", "b seed 0", "c seed 1"], "`cmd3`", "Code 3333"), *cost._provenance(older)]
    assert [s[2] for s in sources] == ["Code 3333", "Code 2222", "Code 1111"]
    assert cost.carried_provenance(sources) == (
        "Rows of c seed 1 are carried from the earlier table (`cmd3`; Code 3333). "
        "Rows of a seed 0 are carried from the earlier table (`cmd2`; Code 2222). "
        "Rows of b are carried from the earlier table (`cmd1`; Code 1111)."
    )
