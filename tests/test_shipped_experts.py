"""The expert and medium policies shipped in the package: they load without SB3 or pickle, are
small, and rank expert > medium > random in return."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("mujoco")

from metadiffuser.data.collect import rollout  # noqa: E402
from metadiffuser.data.policies import ExpertPolicy, RandomPolicy  # noqa: E402
from metadiffuser.envs import MUJOCO_FAMILIES, get_family  # noqa: E402
from metadiffuser.envs.shipped_experts import ROLES, shipped_path  # noqa: E402
from metadiffuser.experts.config import ExpertConfig  # noqa: E402
from metadiffuser.experts.sac import default_expert_config  # noqa: E402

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
    """`metadiffuser expert train --env E` with no options trains what was shipped, far enough."""
    meta = json.loads(shipped_path(env, "expert").with_suffix(".json").read_text())
    shipped = ExpertConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta["expert_config"].items()})
    default = default_expert_config(env)
    assert default.identity() == shipped.identity()
    assert default.steps >= meta["step"]
