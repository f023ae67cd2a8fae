"""SAC experts: the plain actor matches SB3's, training resumes exactly where it stopped, and the
medium snapshot is chosen by return."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")
pytest.importorskip("stable_baselines3")

from metadiffuser.envs.shipped_experts import (
    load_actor,  # noqa: E402
    load_shipped_actor,  # noqa: E402
)
from metadiffuser.experts.config import ExpertConfig  # noqa: E402
from metadiffuser.experts.export import choose_snapshots, export_expert, read_progress  # noqa: E402
from metadiffuser.experts.sac import train_expert  # noqa: E402

TINY = ExpertConfig(env="hopper-param", steps=400, hidden=(16, 16), batch_size=32, learning_starts=100, eval_every=200, device="cpu", threads=1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("expert")
    train_expert(TINY, out, log=lambda *_: None, progress=False)
    return out


def test_training_writes_snapshots_and_progress(trained):
    recs = read_progress(trained)
    assert [r["step"] for r in recs] == [200, 400]
    assert (trained / "snapshots" / "step_00000400.safetensors").exists()
    meta = json.loads((trained / "train_state.json").read_text())
    from safetensors.numpy import load_file

    replay = load_file(str(trained / "train_state.safetensors"))["replay.observations"]
    assert meta["num_timesteps"] == 400 and len(replay) == 400  # every step's transition is kept


def test_plain_actor_matches_sb3(trained):
    from stable_baselines3 import SAC

    from metadiffuser.envs import get_family
    from metadiffuser.experts.sac import TaskSamplingEnv
    from metadiffuser.experts.train_state import load_train_state

    family = get_family("hopper-param")
    model = SAC("MlpPolicy", TaskSamplingEnv(family, 0), buffer_size=400, policy_kwargs={"net_arch": [16, 16]}, device="cpu", batch_size=32)
    load_train_state(trained / "train_state.safetensors", model, TINY)
    assert_actor_matches(model, trained / "snapshots" / "step_00000400.safetensors", family)


def assert_actor_matches(model, snapshot, family) -> None:
    """The exported plain actor acts as the training library's deterministic policy."""
    actor, _ = load_actor(snapshot, family.name)
    obs = np.random.default_rng(0).standard_normal((5, family.obs_dim + family.feature_dim)).astype(np.float32)
    library_action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(actor.act(obs), library_action, atol=1e-5)


def test_resume_continues_from_the_checkpoint(trained, tmp_path):
    import shutil

    out = tmp_path / "resumed"
    shutil.copytree(trained, out)
    longer = ExpertConfig(**{**TINY.to_json(), "hidden": TINY.hidden, "steps": 600})
    train_expert(longer, out, log=lambda *_: None, progress=False)
    assert [r["step"] for r in read_progress(out)] == [200, 400, 600]
    meta = json.loads((out / "train_state.json").read_text())
    assert meta["num_timesteps"] == 600 and meta["n_updates"] > json.loads((trained / "train_state.json").read_text())["n_updates"]
    other = ExpertConfig(**{**TINY.to_json(), "hidden": (32, 32)})
    with pytest.raises(ValueError, match="another config"):
        train_expert(other, out, log=lambda *_: None, progress=False)


def test_choose_snapshots_picks_best_and_half_way():
    recs = [{"step": s, "eval_return": r} for s, r in [(10, -300.0), (20, -200.0), (30, -120.0), (40, -50.0), (50, -60.0)]]
    best, medium = choose_snapshots(recs, random_return=-300.0)
    assert best["step"] == 40
    assert medium["target_return"] == pytest.approx(-175.0) and medium["step"] == 20


def test_choose_snapshots_rescoring_replaces_a_lucky_evaluation():
    recs = [{"step": s, "eval_return": r} for s, r in [(10, -300.0), (20, -200.0), (30, -90.0), (40, -50.0), (50, -60.0)]]
    longer = {30: -95.0, 40: -150.0, 50: -70.0}  # step 40 was lucky at training time
    best, medium = choose_snapshots(recs, random_return=-300.0, score=lambda r: longer[r["step"]], rerank=3)
    assert best["step"] == 50 and best["rescored_return"] == -70.0
    assert medium["target_return"] == pytest.approx(-185.0) and medium["step"] == 20
    only_top = choose_snapshots(recs, random_return=-300.0, score=lambda r: longer[r["step"]], rerank=1)[0]
    assert only_top["step"] == 40


def test_export_and_load(trained, tmp_path):
    summary = export_expert(trained, tmp_path, log=lambda *_: None)
    assert set(summary) >= {"expert", "medium", "random_return"}
    actor = load_shipped_actor("hopper-param", "expert", tmp_path)
    assert actor.act(np.zeros((2, actor.in_dim))).shape == (2, 3)
    with pytest.raises(FileNotFoundError, match="expert train"):
        load_shipped_actor("walker-param", "expert", tmp_path)
    with pytest.raises(ValueError, match="not of"):
        load_actor(tmp_path / "hopper-param" / "expert.safetensors", "walker-param")
    with pytest.raises(ValueError, match="features"):
        actor.act(np.zeros((2, actor.in_dim + 1)))
    assert torch.is_tensor(actor.mu.weight)
    meta = json.loads((tmp_path / "hopper-param" / "expert.json").read_text())
    (proc,) = meta["training_processes"]  # one process trained the fixture
    assert proc["started_step"] == 0 and proc["code_revision"] and proc["library_versions"]["torch"]
    assert proc["library_versions"]["mujoco"] and meta["training_wall_seconds"] > 0 and meta["exported_by"]


def test_training_wall_time_adds_up_the_processes_of_a_resumed_run():
    from metadiffuser.experts.training_log import wall_seconds

    # two processes: the first evaluated at 10 s and 20 s, the resumed one at 5 s and 12 s of its own clock
    progress = [{"step": 1, "seconds": 10.0}, {"step": 2, "seconds": 20.0}, {"step": 3, "seconds": 5.0}, {"step": 4, "seconds": 12.0}]
    assert wall_seconds(progress) == 32.0
    assert wall_seconds([]) == 0.0


def test_cli_export_rescores_the_best_snapshots(trained, tmp_path):
    from metadiffuser.cli import main

    assert main(["expert", "export", "--out", str(trained), "--dest", str(tmp_path), "--rerank", "2"]) == 0
    meta = json.loads((tmp_path / "hopper-param" / "expert.json").read_text())
    assert meta["step"] in (200, 400) and np.isfinite(meta["rescored_return"])
    assert main(["expert", "export", "--out", str(trained), "--dest", str(tmp_path / "plain"), "--rerank", "0"]) == 0
    assert "rescored_return" not in json.loads((tmp_path / "plain" / "hopper-param" / "expert.json").read_text())


SBX_TINY = ExpertConfig(**{**TINY.to_json(), "hidden": TINY.hidden, "backend": "sbx"})


@pytest.fixture(scope="module")
def trained_sbx(tmp_path_factory):
    pytest.importorskip("sbx")
    out = tmp_path_factory.mktemp("expert-sbx")
    train_expert(SBX_TINY, out, log=lambda *_: None, progress=False)
    return out


def test_sbx_state_round_trips_and_its_actor_matches(trained_sbx):
    from metadiffuser.envs import get_family
    from metadiffuser.experts.sac import TaskSamplingEnv, make_model
    from metadiffuser.experts.sbx_backend import state_tensors
    from metadiffuser.experts.train_state import load_train_state

    family = get_family("hopper-param")
    model = make_model(SBX_TINY, TaskSamplingEnv(family, 0), "cpu")
    fresh = {k: v.clone() for k, v in state_tensors(model).items()}
    load_train_state(trained_sbx / "train_state.safetensors", model, SBX_TINY)
    from safetensors.torch import load_file

    saved = {k: v for k, v in load_file(str(trained_sbx / "train_state.safetensors")).items() if k.startswith("sbx.")}
    restored = state_tensors(model)
    assert set(saved) == set(restored) == set(fresh)
    assert all(torch.equal(saved[k], restored[k]) for k in saved)
    assert any(not torch.equal(fresh[k], saved[k]) for k in saved)  # training changed the weights
    assert model.num_timesteps == 400 and model.replay_buffer.pos == 0 and model.replay_buffer.full
    assert_actor_matches(model, trained_sbx / "snapshots" / "step_00000400.safetensors", family)


def test_sbx_resume_continues(trained_sbx, tmp_path):
    import shutil

    out = tmp_path / "resumed"
    shutil.copytree(trained_sbx, out)
    train_expert(ExpertConfig(**{**SBX_TINY.to_json(), "hidden": TINY.hidden, "steps": 600}), out, log=lambda *_: None, progress=False)
    assert [r["step"] for r in read_progress(out)] == [200, 400, 600]
    with pytest.raises(ValueError, match="another config"):  # an SB3 run cannot continue an SBX one
        train_expert(ExpertConfig(**{**TINY.to_json(), "hidden": TINY.hidden, "steps": 800}), out, log=lambda *_: None, progress=False)


def test_configs_written_before_backends_read_as_sb3():
    from metadiffuser.experts.config import config_identity

    old = {k: v for k, v in TINY.to_json().items() if k != "backend"}
    assert config_identity(old) == TINY.identity() != SBX_TINY.identity()
    with pytest.raises(ValueError, match="backend"):
        ExpertConfig(backend="jax")


def test_healthy_shaping_ends_training_episodes_on_a_fall_and_pays_for_health():
    from metadiffuser.envs import get_family
    from metadiffuser.experts.sac import TaskSamplingEnv

    family = get_family("hopper-param")  # CORRO's: never terminates, no alive bonus
    plain, shaped = TaskSamplingEnv(family, 0), TaskSamplingEnv(family, 0, "healthy")
    for env in (plain, shaped):
        env.reset()
    rng = np.random.default_rng(0)
    steps = 0
    for _ in range(200):
        steps += 1
        a = rng.uniform(-1, 1, family.act_dim)
        _, r0, term0, _, _ = plain.step(a)
        _, r1, term1, _, _ = shaped.step(a)
        healthy = shaped.env.unwrapped.is_healthy
        assert not term0 and r1 == pytest.approx(r0 + float(healthy)) and term1 == (not healthy)
        if term1:
            break
    assert term1 and steps < 200  # random actions topple it, and the shaped episode ends there
    with pytest.raises(ValueError, match="train_shaping"):
        ExpertConfig(train_shaping="alive")


def test_family_task_pool_trains_on_the_familys_own_tasks_only():
    from metadiffuser.envs import get_family
    from metadiffuser.experts.config import config_identity
    from metadiffuser.experts.sac import TaskSamplingEnv

    family = get_family("hopper-param")
    own = {tuple(t.params) for t in family.all_tasks()}
    pooled, sampled = TaskSamplingEnv(family, 0, task_pool="family"), TaskSamplingEnv(family, 1)  # seed 0 would replay task_seed 0's draws
    drawn = set()
    for _ in range(60):
        obs, _ = pooled.reset()
        drawn.add(tuple(pooled.params))
        assert np.allclose(obs[family.obs_dim :], family.expert_features(pooled.params))  # the features match the task run
        sampled.reset()
        assert tuple(sampled.params) not in own
    assert drawn <= own and len(drawn) > 20  # 60 draws from 40 tasks: most of them, nothing else
    assert config_identity({**TINY.to_json(), "task_pool": "sampled"}) == config_identity({k: v for k, v in TINY.to_json().items() if k != "task_pool"})
    assert ExpertConfig(task_pool="family").identity() != ExpertConfig().identity()
    with pytest.raises(ValueError, match="task_pool"):
        ExpertConfig(task_pool="train")
    with pytest.raises(ValueError, match="task_pool"):
        TaskSamplingEnv(family, 0, task_pool="test")


@pytest.mark.parametrize("backend", ["sb3", "sbx"])
def test_a_fixed_entropy_coefficient_and_fewer_updates_train_and_resume(trained, backend, tmp_path):
    """CORRO's expert recipe (alpha fixed at 0.2, one update per 2 env steps) on either backend: half
    the updates of the default, a state without an entropy optimiser that still resumes."""
    if backend == "sbx":
        pytest.importorskip("sbx")
    cfg = ExpertConfig(**{**TINY.to_json(), "hidden": TINY.hidden, "backend": backend, "ent_coef": "0.2", "train_freq": 2})
    train_expert(cfg, tmp_path, log=lambda *_: None, progress=False)
    meta = json.loads((tmp_path / "train_state.json").read_text())
    if backend == "sb3":  # SB3 updates once per rollout that ends past learning_starts (100): steps 101-399 by default (299), every other step here (149)
        assert json.loads((trained / "train_state.json").read_text())["n_updates"] == 299 and meta["n_updates"] == 149
    train_expert(ExpertConfig(**{**cfg.to_json(), "hidden": TINY.hidden, "steps": 600}), tmp_path, log=lambda *_: None, progress=False)
    assert [r["step"] for r in read_progress(tmp_path)] == [200, 400, 600]
    with pytest.raises(ValueError, match="another config"):  # the default (tuned alpha) cannot continue it
        train_expert(ExpertConfig(**{**TINY.to_json(), "hidden": TINY.hidden, "backend": backend, "steps": 800}), tmp_path, log=lambda *_: None, progress=False)


def test_rollouts_of_several_steps_still_evaluate_and_save_every_eval_every_steps(tmp_path):
    """With train_freq 3, rollouts end at multiples of 3 (and a run resumed at an odd step never ends one
    at a multiple of eval_every): the evaluation, snapshot and state come at the first rollout end past
    each multiple, and at the end of the run."""
    from metadiffuser.experts.sac import evaluation_due

    assert evaluation_due(199, 201, 200, 400) and not evaluation_due(201, 204, 200, 400)
    assert evaluation_due(399, 402, 200, 400) and evaluation_due(548263, 550001, 10_000, 600_000)
    assert not evaluation_due(402, 405, 200, 400)  # past the end already: only the first crossing counts
    cfg = ExpertConfig(**{**TINY.to_json(), "hidden": TINY.hidden, "train_freq": 3})
    train_expert(cfg, tmp_path, log=lambda *_: None, progress=False)
    assert [r["step"] for r in read_progress(tmp_path)] == [201, 402]
    assert json.loads((tmp_path / "train_state.json").read_text())["num_timesteps"] == 402
    logs: list[str] = []
    train_expert(ExpertConfig(**{**cfg.to_json(), "hidden": TINY.hidden, "steps": 600}), tmp_path, log=logs.append, progress=False)
    assert [r["step"] for r in read_progress(tmp_path)] == [201, 402, 600]
    assert "resuming hopper-param at step 402" in logs[0] and "trained to step 600" in logs[-1]
    assert sorted(p.name for p in (tmp_path / "snapshots").glob("*.safetensors"))[-1] == "step_00000600.safetensors"


def test_entropy_and_update_settings_are_checked_and_old_configs_read_as_the_defaults():
    from metadiffuser.experts.config import config_identity

    for bad in ("0", "-0.1", "alpha"):
        with pytest.raises(ValueError, match="ent_coef"):
            ExpertConfig(ent_coef=bad)
    with pytest.raises(ValueError, match="train_freq"):
        ExpertConfig(train_freq=0)
    old = {k: v for k, v in TINY.to_json().items() if k not in ("ent_coef", "train_freq", "gradient_steps")}
    assert config_identity(old) == TINY.identity()


@pytest.mark.parametrize("algo", ["crossq", "tqc"])
def test_crossq_and_tqc_train_resume_and_export_the_librarys_policy(algo, tmp_path):
    """SBX's CrossQ (batch-renormalised actor and critics, past its renorm warm-up here) and TQC: the
    state round-trips through a resume, and the plain actor (CrossQ's renorm folded into its Dense
    layers) acts as the library's deterministic policy."""
    pytest.importorskip("sbx")
    from metadiffuser.envs import get_family
    from metadiffuser.experts.sac import TaskSamplingEnv, make_model
    from metadiffuser.experts.sbx_backend import state_tensors
    from metadiffuser.experts.train_state import load_train_state

    extra = {"renorm_warmup": 50, "critic_hidden": (32, 32)} if algo == "crossq" else {"layer_norm": True, "dropout": 0.01}
    cfg = ExpertConfig(**{**SBX_TINY.to_json(), "hidden": TINY.hidden, "algo": algo, **extra})
    train_expert(cfg, tmp_path, log=lambda *_: None, progress=False)
    family = get_family("hopper-param")
    model = make_model(cfg, TaskSamplingEnv(family, 0), "cpu")
    load_train_state(tmp_path / "train_state.safetensors", model, cfg)
    assert_actor_matches(model, tmp_path / "snapshots" / "step_00000400.safetensors", family)
    if algo == "crossq":  # the running statistics are part of the state, and they moved
        stats = [k for k in state_tensors(model) if "batch_stats" in k and k.endswith("['mean']")]
        assert stats and any(state_tensors(model)[k].abs().sum() > 0 for k in stats)
    train_expert(ExpertConfig(**{**cfg.to_json(), "hidden": TINY.hidden, "steps": 600}), tmp_path, log=lambda *_: None, progress=False)
    assert [r["step"] for r in read_progress(tmp_path)] == [200, 400, 600]
    with pytest.raises(ValueError, match="another config"):  # plain SAC cannot continue it
        train_expert(ExpertConfig(**{**SBX_TINY.to_json(), "hidden": TINY.hidden, "steps": 800}), tmp_path, log=lambda *_: None, progress=False)


def test_learner_settings_are_checked_and_old_configs_read_as_plain_sac():
    from metadiffuser.experts.config import config_identity

    with pytest.raises(ValueError, match="algo"):
        ExpertConfig(backend="sbx", algo="droq")
    for bad in ({"algo": "crossq"}, {"layer_norm": True}, {"critic_hidden": (256, 256)}):
        with pytest.raises(ValueError, match="backend sbx"):
            ExpertConfig(backend="sb3", **bad)
    with pytest.raises(ValueError, match="dropout"):
        ExpertConfig(backend="sbx", dropout=1.5)
    old = {k: v for k, v in SBX_TINY.to_json().items() if k not in ("algo", "critic_hidden", "layer_norm", "dropout", "renorm_warmup")}
    assert config_identity(old) == SBX_TINY.identity() != ExpertConfig(**{**SBX_TINY.to_json(), "algo": "tqc"}).identity()


@pytest.fixture(scope="module")
def per_task_runs(trained_sbx, tmp_path_factory):
    """Per-task experts of tasks 3 and 7, fine-tuned from the conditioned SBX run."""
    out = tmp_path_factory.mktemp("tasks")
    for k in (3, 7):
        cfg = ExpertConfig(**{**SBX_TINY.to_json(), "task": k, "init_from": str(trained_sbx)})
        train_expert(cfg, out / f"task_{k:02d}", log=lambda *_: None, progress=False)
    return out


def test_a_per_task_expert_trains_and_is_evaluated_on_its_task_starting_from_a_conditioned_run(trained_sbx, per_task_runs, tmp_path):
    """`task` makes every training episode that one task and evaluates there; `init_from` starts the
    learner from another run's networks (not its replay buffer or step count); a run with other
    network sizes cannot be the start."""
    from metadiffuser.envs import get_family
    from metadiffuser.experts.sac import TaskSamplingEnv, evaluate_policy, expert_policy, make_model, own_task
    from metadiffuser.experts.sbx_backend import state_tensors
    from metadiffuser.experts.train_state import load_learner_state

    family = get_family("hopper-param")
    env = TaskSamplingEnv(family, 0, task_pool="family", task=7)
    for _ in range(3):
        obs, _ = env.reset()
        assert np.array_equal(env.params, family.all_tasks()[7].params) and np.allclose(obs[family.obs_dim :], family.expert_features(env.params))
    cfg = ExpertConfig(**{**SBX_TINY.to_json(), "task": 7, "init_from": str(trained_sbx)})
    model = make_model(cfg, env, "cpu")
    load_learner_state(trained_sbx, model, cfg)
    from safetensors.torch import load_file

    saved = {k: v for k, v in load_file(str(trained_sbx / "train_state.safetensors")).items() if k.startswith("sbx.")}
    assert all(torch.equal(saved[k], v) for k, v in state_tensors(model).items())
    assert model.num_timesteps == 0 and model.replay_buffer.pos == 0 and not model.replay_buffer.full
    policy = expert_policy(family, load_actor(trained_sbx / "snapshots" / "step_00000400.safetensors", "hopper-param")[0])
    from metadiffuser.data.collect import rollout

    own = float(np.mean([ep.episode_return for ep in rollout(family, own_task(family, 7), policy, 3, 777)]))
    assert evaluate_policy(family, policy, task=7) == pytest.approx(own) != pytest.approx(evaluate_policy(family, policy))
    out = per_task_runs / "task_07"
    assert [r["step"] for r in read_progress(out)] == [200, 400]
    assert json.loads((out / "expert_config.json").read_text())["task"] == 7
    with pytest.raises(ValueError, match="hidden"):
        train_expert(ExpertConfig(**{**cfg.to_json(), "hidden": (8, 8)}), tmp_path / "other", log=lambda *_: None, progress=False)
    with pytest.raises(FileNotFoundError, match="init_from"):
        train_expert(ExpertConfig(**{**cfg.to_json(), "init_from": str(tmp_path / "none")}), tmp_path / "none-start", log=lambda *_: None, progress=False)
    with pytest.raises(ValueError, match="task 40"):
        TaskSamplingEnv(family, 0, task=40)
    with pytest.raises(ValueError, match="task"):
        ExpertConfig(task=-2)


def test_distillation_teaches_one_conditioned_student_each_tasks_teacher(trained_sbx, per_task_runs, tmp_path):
    """Per-task runs fine-tuned from a conditioned run distil into one actor: the student starts
    from the conditioned run's best snapshot, moves toward each task's teacher on the states it
    visits, and lands as <env>/expert.safetensors (+ the shipped medium) that a family can use."""
    from metadiffuser.envs import get_family
    from metadiffuser.envs.shipped_experts import WEIGHTS_DIR
    from metadiffuser.experts.distill import DistillConfig, _inputs, best_teachers, distill_run
    from metadiffuser.experts.sac import own_task

    teachers = best_teachers(per_task_runs)
    assert sorted(teachers) == [3, 7]
    family = get_family("hopper-param")
    start = load_actor(trained_sbx / "snapshots" / "step_00000400.safetensors", "hopper-param")[0]

    def gap(actor) -> float:  # mean squared distance to each task's teacher on that teacher's states
        out = []
        for k, teacher in teachers.items():
            task = own_task(family, k)
            from metadiffuser.data.collect import rollout
            from metadiffuser.experts.sac import expert_policy

            x = _inputs(family, rollout(family, task, expert_policy(family, teacher), 1, 5)[0].observations[:-1], task.params)
            out.append(float(np.mean((actor.act(x) - teacher.act(x)) ** 2)))
        return float(np.mean(out))

    dest = distill_run(per_task_runs, tmp_path / "out", DistillConfig(rounds=1, episodes=1, steps=300, eval_episodes=1), log=lambda *_: None)
    student, meta = load_actor(dest / "expert.safetensors", "hopper-param")
    assert meta["teacher_tasks"] == [3, 7] and len(meta["rounds"]) == 2 and meta["teacher_config"]["init_from"] == str(trained_sbx)
    assert gap(student) < 0.5 * gap(start)
    medium, mmeta = load_actor(dest / "medium.safetensors", "hopper-param")  # the student's start: the best snapshot
    best = max(read_progress(trained_sbx), key=lambda r: (r["eval_return"], r["step"]))["step"]
    first = load_actor(trained_sbx / "snapshots" / f"step_{best:08d}.safetensors", "hopper-param")[0]
    assert all(torch.equal(a, b) for a, b in zip(medium.state_dict().values(), first.state_dict().values()))
    assert mmeta["role"] == "medium" and mmeta["step"] == best < meta["step"] == 400 + 2 * 400 and meta["start_step"] == 400
    assert mmeta["expert_config"] == meta["start_config"] == json.loads((trained_sbx / "expert_config.json").read_text())
    assert meta["eval_return"] == meta["rounds"][-1]["mean_return"] and np.isfinite(meta["random_return"])
    family.use_experts_from(tmp_path / "out")
    x = _inputs(family, np.zeros((1, family.obs_dim)), own_task(family, 3).params)
    assert np.allclose(family.expert_action(x[:, : family.obs_dim], own_task(family, 3).params), student.act(x))
    with pytest.raises(FileNotFoundError, match="train-tasks"):
        best_teachers(tmp_path / "none")
    with pytest.raises(ValueError, match="onto itself"):  # shipping must not copy the shipped medium onto itself
        distill_run(per_task_runs, WEIGHTS_DIR, DistillConfig(rounds=0, steps=1, medium="shipped"), log=lambda *_: None)
    with pytest.raises(ValueError, match="medium"):
        DistillConfig(medium="best")
    half = distill_run(per_task_runs, tmp_path / "half", DistillConfig(rounds=0, steps=1, eval_episodes=1, medium="half"), log=lambda *_: None)
    hmeta = json.loads((half / "medium.json").read_text())
    snap = load_actor(trained_sbx / "snapshots" / f"step_{hmeta['step']:08d}.safetensors", "hopper-param")[0]
    assert all(torch.equal(a, b) for a, b in zip(load_actor(half / "medium.safetensors", "hopper-param")[0].state_dict().values(), snap.state_dict().values()))


def test_the_half_way_medium_is_the_snapshot_nearest_half_way_from_random_to_the_student():
    from metadiffuser.experts.distill import _medium_record

    recs = [{"step": s, "eval_return": r} for s, r in ((10, 10.0), (20, 120.0), (30, 190.0), (40, 320.0), (50, 300.0))]
    assert _medium_record(recs, "half", random_return=-20.0, student_return=400.0)["step"] == 30  # goal 190
    assert _medium_record(recs, "half", random_return=0.0, student_return=240.0)["step"] == 20  # goal 120
    assert _medium_record(recs, "start", random_return=-20.0, student_return=400.0)["step"] == 40  # the best


def test_train_tasks_defaults_to_the_familys_per_task_recipe_from_the_default_run(tmp_path, monkeypatch):
    """`expert train-tasks --env E` with no flags fine-tunes `expert train`'s default run
    (runs/experts/E) with TASK_DEFAULTS over the family's DEFAULTS, into runs/experts-tasks/E."""
    from metadiffuser.experts.command import main
    from metadiffuser.experts.config import DEFAULTS, TASK_DEFAULTS
    from metadiffuser.experts.sac import default_expert_config, default_task_config

    cfg = default_task_config("hopper-param", "runs/experts/hopper-param")
    assert cfg.steps == TASK_DEFAULTS["hopper-param"]["steps"] < default_expert_config("hopper-param").steps
    assert cfg.algo == DEFAULTS["hopper-param"]["algo"] and cfg.task == -1 and cfg.init_from == "runs/experts/hopper-param"
    assert default_task_config("cheetah-vel").identity() == default_expert_config("cheetah-vel").identity()  # no per-task recipe
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match="init_from runs/experts/hopper-param"):
        main(["train-tasks", "--env", "hopper-param", "--tasks", "3", "--quiet"])
    assert json.loads((tmp_path / "runs/experts-tasks/hopper-param/task_03/expert_config.json").read_text())["task"] == 3
