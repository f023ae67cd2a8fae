"""The planner agent (`agent = planner`): MetaDiffuser, its ablations and generators.

    pretrain   E, R, P on the training tasks (eq. 1)            -> seed_<s>/context.safetensors
    train      the plan generator on the z bank (eq. 5)        -> seed_<s>/diffusion.safetensors
    load       a PlannerAgent: the planner and its test-task contexts
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import torch

from metadiffuser.checkpoint import module_tensors
from metadiffuser.config import Config
from metadiffuser.context.ground_truth import gt_contexts
from metadiffuser.context.models import ContextModel
from metadiffuser.context.pretrain import pretrain_context
from metadiffuser.context.window_reward import return_windows, train_window_return
from metadiffuser.context.z_bank import fixed_z_bank, learned_z_bank
from metadiffuser.data.episodes import TaskDataset
from metadiffuser.data.prepare import Windows, fit_normalizers, plan_arrays
from metadiffuser.envs import Task, TaskFamily
from metadiffuser.evaluation.rollout import infer_contexts
from metadiffuser.loading import context_data, train_data
from metadiffuser.methods.components import context_of, encoder_of, generator_of
from metadiffuser.methods.generators import fresh_window_return, has_window_return
from metadiffuser.methods.specs import AgentSpec
from metadiffuser.planning.planner import Planner, ReplanningPolicy
from metadiffuser.runs import CONTEXT_SECTIONS, RunDir, family_of, load_stage_checkpoint, locked
from metadiffuser.runtime import Log, resolve_device, seed_everything
from metadiffuser.stage import StageJob

DIFFUSION_SECTIONS = ("data", "context", "diffusion")


# (warm-start datasets of the test tasks, generator) -> their contexts [n_tasks, z_dim]
ContextSource = Callable[[list[TaskDataset], torch.Generator], torch.Tensor]


class PlannerAgent:
    """A Planner (MetaDiffuser, its ablations, CVAE-Planner) and where its contexts come from:
    inferred from warm-start data by the learned encoder, or the tasks' true parameters (Ours+GT)."""

    def __init__(self, planner: Planner, contexts: ContextSource):
        self.planner, self._contexts = planner, contexts

    def contexts(self, warm: list[TaskDataset], generator: torch.Generator) -> torch.Tensor:
        return self._contexts(warm, generator)

    def policy(self, warm: list[TaskDataset], episodes_per_task: int, generator: torch.Generator) -> ReplanningPolicy:
        z = self.contexts(warm, generator)
        return ReplanningPolicy(self.planner, z.repeat_interleave(episodes_per_task, dim=0), generator)

    def with_planner(self, planner: Planner) -> PlannerAgent:
        """The same contexts for another planner (e.g. the same models with other solver settings)."""
        return PlannerAgent(planner, self._contexts)


@locked("pretrain")
def pretrain(cfg: Config, run: RunDir, seed: int, force: bool = False, log: Log = print, progress: bool = True) -> None:
    pretrain_to(cfg, run, seed, "context", force, log, progress)


def pretrain_to(cfg: Config, run: RunDir, seed: int, name: str, force: bool, log: Log, progress: bool) -> None:
    """Trains the context model of `cfg.context` (its encoder's objective) -> seed_<s>/<name>.safetensors;
    the TD agents keep theirs under their own name, beside a planner's."""
    job = StageJob(cfg, run, seed, "context", name, CONTEXT_SECTIONS, force, log, progress, "pretrain")
    if not job.pending():
        return
    family, tasks, by_q = train_data(cfg, run)
    norms = fit_normalizers([ds for q in by_q for ds in by_q[q]])
    windows, trans = context_data(cfg, family, by_q, norms)
    enc = encoder_of(cfg)
    fixed_z = gt_contexts(family, tasks, cfg.context.z_dim) if enc.ground_truth else None
    with job.training(seed_everything(seed)) as rt:
        model = pretrain_context(cfg.context, windows, trans, family.obs_dim, family.act_dim, rt, fixed_z, enc.build, enc.objective)
        job.save({**module_tensors(model, "model"), **norms.state_dict()}, job.meta(family, rt.seconds(), context=asdict(cfg.context)))


RAW = "raw"  # prefix of a snapshot's raw (non-EMA) weights


def training_z_bank(cfg: Config, family: TaskFamily, tasks: list[Task], context: ContextModel, windows: Windows, gen: torch.Generator) -> torch.Tensor:
    """[n_train, z_bank, z_dim]: the contexts the generator is trained on."""
    if encoder_of(cfg).ground_truth:
        return fixed_z_bank(gt_contexts(family, tasks, cfg.context.z_dim), cfg.diffusion.z_bank)
    return learned_z_bank(context, windows, len(tasks), len(cfg.context.train_qualities), cfg.diffusion.z_bank, cfg.diffusion.z_windows, gen)


@locked("train")
def train(cfg: Config, run: RunDir, seed: int, force: bool = False, log: Log = print, progress: bool = True) -> None:
    job = StageJob(cfg, run, seed, "diffusion", "diffusion", DIFFUSION_SECTIONS, force, log, progress)
    if not job.pending():
        return
    context, norms = context_of(cfg, run, seed, resolve_device(cfg.device))
    family, tasks, by_q = train_data(cfg, run)
    plans = plan_arrays(by_q["expert"], norms, cfg.diffusion.horizon, family.obs_dim)
    windows, _ = context_data(cfg, family, by_q, norms)
    gen = seed_everything(seed + 1)
    z_bank = training_z_bank(cfg, family, tasks, context, windows, gen)
    extra, reward_seconds = {}, 0.0
    if has_window_return(cfg):  # J's own model, on the same z bank; its own generator, so runs without one stay as they were
        returns = return_windows([[by_q[q][i] for q in cfg.context.train_qualities] for i in range(len(tasks))], norms, cfg.diffusion.horizon, family.obs_dim, family.act_dim)
        with job.training(seed_everything(seed + 4), state="window_reward") as rt:
            wr = train_window_return(fresh_window_return(cfg, family.obs_dim, family.act_dim), returns, z_bank, cfg.context.steps, cfg.context.lr, 256, rt)
            reward_seconds = rt.seconds()  # J's model is trained for this stage: its checkpoint counts the time
        extra = module_tensors(wr, "window_reward")

    with job.training(gen) as rt:

        def meta(**more: object) -> dict:
            return job.meta(family, reward_seconds + rt.seconds(), z_dim=cfg.context.z_dim, diffusion=asdict(cfg.diffusion), **more)

        def keep_snapshot(step: int, modules: dict) -> None:
            # what the finished checkpoint would hold at this step: the EMA weights where the trainer keeps
            # them (diffusion), else its model (CVAE); beside an EMA, the raw weights too (eval.weights raw)
            model = modules["ema"] if "ema" in modules else modules["model"]
            raw = module_tensors(modules["model"], RAW) if "ema" in modules else {}
            job.save({**module_tensors(model, "ema"), **raw, **extra, **norms.state_dict()}, meta(snapshot_step=step), run.snapshot(seed, "diffusion", step))

        rt = replace(rt, snapshot_every=cfg.snapshot_every, on_snapshot=keep_snapshot)
        model = generator_of(cfg).train(cfg.diffusion, plans, z_bank, family.obs_dim, family.act_dim, rt)
        job.save({**module_tensors(model, "ema"), **extra, **norms.state_dict()}, meta())


def test_context_source(cfg: Config, family: TaskFamily, planner: Planner) -> ContextSource:
    """How the planner gets each test task's z: its true parameters (Ours+GT), or E on the task's
    warm-start data (`eval.context_windows` windows)."""
    if encoder_of(cfg).ground_truth:
        return lambda warm, gen: gt_contexts(family, [ds.task for ds in warm], cfg.context.z_dim).to(planner.device)
    return lambda warm, gen: infer_contexts(planner.context, warm, planner.norms, cfg.eval.context_windows, family.obs_dim, family.act_dim, gen)


def generator_checkpoint(cfg: Config, run: RunDir, seed: int) -> Path:
    """The finished plan generator, or with `eval.snapshot` the one kept after that many steps."""
    step = cfg.eval.snapshot
    if step <= 0:
        return run.ckpt(seed, "diffusion")
    path = run.snapshot(seed, "diffusion", step)
    if not path.exists():
        kept = run.snapshots(seed, "diffusion")
        have = f"the steps kept there: {', '.join(map(str, kept))}" if kept else "none were kept; train with --snapshot-every N"
        raise FileNotFoundError(f"no plan-generator snapshot at step {step} for seed {seed} in {run.root} ({have})")
    return path


def planning_weights(tensors: dict[str, torch.Tensor], weights: str, path: Path) -> dict[str, torch.Tensor]:
    """The checkpoint's tensors with the chosen weights under the `ema` prefix the planner reads."""
    if weights == "ema":
        return tensors
    raw = {k: v for k, v in tensors.items() if k.startswith(RAW + ".")}
    if not raw:
        why = "only the snapshots kept beside an EMA do; the finished checkpoint keeps the EMA's"
        raise ValueError(f"{path} holds no raw weights ({why}): drop --eval.weights raw or pick --eval.snapshot")
    rest = {k: v for k, v in tensors.items() if not k.startswith(("ema.", RAW + "."))}
    return {**rest, **{"ema." + k[len(RAW) + 1 :]: v for k, v in raw.items()}}


def load(cfg: Config, run: RunDir, seed: int, device: torch.device) -> PlannerAgent:
    context, norms = context_of(cfg, run, seed, device)
    path = generator_checkpoint(cfg, run, seed)
    tensors, meta = load_stage_checkpoint(cfg, path, "diffusion", DIFFUSION_SECTIONS)
    tensors = planning_weights(tensors, cfg.eval.weights, path)
    planner = generator_of(cfg).planner(cfg, tensors, meta, context, norms, device)
    return PlannerAgent(planner, test_context_source(cfg, family_of(cfg), planner))


AGENT = AgentSpec(
    "planner",
    sections=DIFFUSION_SECTIONS,
    stages=(("pretrain", pretrain), ("train", train)),
    load=load,
    method=lambda cfg: generator_of(cfg).method(cfg),
    keeps_snapshots=True,
)
