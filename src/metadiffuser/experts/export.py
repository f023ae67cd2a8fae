"""Choosing and shipping a trained expert: the best evaluated snapshot (re-scored with more
episodes, since one training-time evaluation is often a lucky draw) becomes the expert, and an
earlier one at about half its return the medium policy."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from metadiffuser.data.policies import RandomPolicy
from metadiffuser.envs.shipped_experts import WEIGHTS_DIR, load_actor, save_actor, shipped_path
from metadiffuser.experts.config import read_expert_config
from metadiffuser.experts.sac import evaluate_policy, expert_policy, mujoco_family, snapshot_path
from metadiffuser.experts.training_log import training_provenance
from metadiffuser.runtime import Log


def read_progress(out: Path) -> list[dict]:
    path = Path(out) / "progress.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"no progress.jsonl in {out}: train the expert first (`metadiffuser expert train`)")
    recs = {}
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    for i, line in enumerate(lines):
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:  # a kill during the append: the last line may be cut short
                break
            raise ValueError(f"{path}: line {i + 1} is not JSON") from None
        recs[r["step"]] = r  # a resumed run may repeat a step; the last line wins
    return [recs[k] for k in sorted(recs)]


def best_record(records: list[dict]) -> dict:
    """The best training-time evaluation (the later one on a tie)."""
    return max(records, key=_rank)


def _rank(record: dict) -> tuple:
    return record["eval_return"], record["step"]


def choose_snapshots(records: list[dict], random_return: float, target: float = 0.5, score=None, rerank: int = 3) -> tuple[dict, dict]:
    """The expert is the best evaluated snapshot; the medium one is the earlier snapshot whose
    return is nearest `target` of the way from the random to the expert return.

    Each training-time evaluation is a handful of episodes, so the single best one is often a
    lucky draw; with `score(record) -> return` (a longer evaluation), the `rerank` best
    snapshots are evaluated again and the best of those re-scored returns wins."""
    if not records:
        raise ValueError("no evaluated snapshots to choose from")
    ranked = sorted(records, key=_rank, reverse=True)
    if score is None:
        best = ranked[0]
        best_return = best["eval_return"]
    else:
        rescored = [{**r, "rescored_return": float(score(r))} for r in ranked[: max(rerank, 1)]]
        best = max(rescored, key=lambda r: (r["rescored_return"], r["step"]))
        best_return = best["rescored_return"]
    goal = random_return + target * (best_return - random_return)
    earlier = [r for r in records if r["step"] < best["step"]] or [best]
    medium = min(earlier, key=lambda r: abs(r["eval_return"] - goal))
    return best, {**medium, "target_return": goal}


RERANK_SEED = 4242  # the re-scoring episodes differ from the training-time evaluations (seed 777)


def export_expert(out: Path, dest: Path | None = None, target: float = 0.5, log: Log = print, rerank: int = 3) -> dict:
    """Copy the chosen expert and medium snapshots of a training run to the shipped weights
    (the expert: the best of the `rerank` best-evaluated snapshots, evaluated again; 0: no re-scoring)."""
    out = Path(out)
    cfg = read_expert_config(out)
    family = mujoco_family(cfg.env)
    random_return = evaluate_policy(family, RandomPolicy(family.act_dim))

    def score(rec: dict) -> float:  # 3x the episodes of a training-time evaluation, other seeds
        actor, _ = load_actor(snapshot_path(out, rec["step"]), cfg.env)
        policy = expert_policy(family, actor)
        return float(np.mean([evaluate_policy(family, policy, seed=RERANK_SEED + 1000 * i) for i in range(3)]))

    records = read_progress(out)
    best, medium = choose_snapshots(records, random_return, target, score if rerank > 0 else None, rerank)
    summary = {"env": cfg.env, "random_return": random_return, "expert_config": cfg.to_json()}
    training = training_provenance(out, [r for r in records if r["step"] <= best["step"]])
    for role, rec in (("expert", best), ("medium", medium)):
        actor, meta = load_actor(snapshot_path(out, rec["step"]), cfg.env)
        path = shipped_path(cfg.env, role, dest or WEIGHTS_DIR)
        info = {"family": cfg.env, "role": role, "step": rec["step"], "eval_return": rec["eval_return"], "random_return": random_return}
        if "rescored_return" in rec:
            info["rescored_return"] = rec["rescored_return"]
        save_actor(path, actor, {**info, "expert_config": cfg.to_json(), **training})
        summary[role] = info
        log(f"[expert] {cfg.env} {role}: snapshot at step {rec['step']} (eval return {rec['eval_return']:.2f}) -> {path}")
    return summary
