"""The expert and medium policies shipped in the package: they load without SB3 or pickle, are
small, and rank expert > medium > random in return."""

from __future__ import annotations

import dataclasses
import json

import pytest

pytest.importorskip("mujoco")

from metadiffuser.data.collect import rollout  # noqa: E402
from metadiffuser.data.policies import ExpertPolicy, RandomPolicy  # noqa: E402
from metadiffuser.envs import MUJOCO_FAMILIES, get_family  # noqa: E402
from metadiffuser.envs.shipped_experts import ROLES, shipped_path  # noqa: E402
from metadiffuser.experts.config import config_identity  # noqa: E402
from metadiffuser.experts.distill import DistillConfig, default_distill_config  # noqa: E402
from metadiffuser.experts.sac import default_expert_config, default_task_config  # noqa: E402

SHIPPED = MUJOCO_FAMILIES  # every MuJoCo family, the PEARL variants included


@pytest.mark.parametrize("env", SHIPPED)
def test_shipped_experts_are_small_and_ordered(env):
    family = get_family(env)
    for role in ROLES:
        path = shipped_path(env, role)
        assert path.exists(), f"missing shipped {role} policy for {env}: {path}"
        assert path.stat().st_size < 1_000_000
    info = family.expert_info()
    assert info["medium"]["step"] < info["expert"]["step"]
    assert info["expert"]["random_return"] < info["medium"]["eval_return"] < info["expert"]["eval_return"]
    tasks = family.test_tasks()[:4]  # a few tasks: one episode of one task is too noisy for Hopper
    ret = {
        name: sum(rollout(family, t, pol, 1, seed=3)[0].episode_return for t in tasks) / len(tasks)
        for name, pol in (("expert", ExpertPolicy(family.expert_action)), ("medium", ExpertPolicy(family.medium_action)), ("random", RandomPolicy(family.act_dim)))
    }
    assert ret["expert"] > ret["medium"] > ret["random"], ret


@pytest.mark.parametrize("env", SHIPPED)
def test_the_retrain_command_defaults_to_the_shipped_experts_settings(env):
    """`metadiffuser expert train --env E` with no options trains what was shipped, far enough; for a
    distilled expert, `expert train`, `expert train-tasks` and `expert distill` with no options do."""
    meta = json.loads(shipped_path(env, "expert").with_suffix(".json").read_text())
    default = default_expert_config(env)
    if "distilled_from" not in meta:
        assert default.identity() == config_identity(meta["expert_config"])
        assert default.steps >= meta["step"]
        return
    start, teacher = meta["start_config"], meta["teacher_config"]
    # the per-task runs start from the conditioned run's state, which may stop before its configured steps
    assert default.identity() == config_identity(start) and default.steps >= meta.get("start_step", start["steps"])
    per_task = dataclasses.replace(default_task_config(env, teacher["init_from"]), task=teacher["task"])
    assert per_task.identity() == config_identity(teacher) and per_task.steps >= teacher["steps"]
    assert default_distill_config(env) == DistillConfig(**meta["distill_config"])
    assert meta["teacher_tasks"] == [t.index for t in get_family(env).all_tasks()], "distilled from some tasks only"
