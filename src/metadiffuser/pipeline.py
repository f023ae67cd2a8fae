"""The pipeline stages, each reading and writing one run directory.

    <out>/config.json                      the full config of the run
    <out>/data/                            Minari datasets + index.json (collect)
    <out>/seed_<s>/context.safetensors     E, R, P + normalisers (pretrain), .json metadata beside
    <out>/seed_<s>/diffusion.safetensors   EMA noise model (train)
    <out>/seed_<s>/prompt_dt.safetensors   the Prompt-DT baseline instead (agent = prompt-dt)
    <out>/tb/                              TensorBoard logs
    <out>/results.json, report.md, results.csv   (evaluate)

A stage whose output exists and was made with the same config is skipped, so an interrupted
`run` resumes at the first unfinished stage; `force=True` redoes it.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from metadiffuser.baselines.cvae import CVAEPlanner, PlanCVAE, train_cvae
from metadiffuser.baselines.prompt_dt import PromptDT, PromptDTPolicy, Segments, train_prompt_dt, warm_start_prompts
from metadiffuser.checkpoint import CheckpointError, atomic_write_text, load_checkpoint, load_module, module_tensors, read_meta, save_checkpoint
from metadiffuser.config import Config, config_from_json
from metadiffuser.context.ground_truth import gt_contexts
from metadiffuser.context.models import ContextModel
from metadiffuser.context.pretrain import encode_task_windows, pretrain_context
from metadiffuser.data.collect import collect_task, make_behaviour_policies
from metadiffuser.data.episodes import QUALITIES, DatasetError
from metadiffuser.data.normalizer import Normalizer, TrajectoryNormalizers
from metadiffuser.data.prepare import context_arrays, fit_normalizers, plan_arrays
from metadiffuser.data.storage import load_datasets, read_index, save_collection
from metadiffuser.diffusion.process import GaussianDiffusion
from metadiffuser.diffusion.train import build_unet, train_diffusion
from metadiffuser.envs import get_family
from metadiffuser.evaluation.report import csv_table, make_record, markdown_table, summarize, summary_columns, write_results
from metadiffuser.evaluation.rollout import TimedPolicy, infer_contexts, oracle_policy, run_episodes
from metadiffuser.planning.planner import Planner, ReplanningPolicy
from metadiffuser.resume import StageLock, TrainRuntime, clear_state
from metadiffuser.runtime import resolve_device, seed_everything, set_threads, tb_writer

CONTEXT_SECTIONS = ("data", "context")
RUNTIME_KEYS = ("seeds", "threads", "workers", "device", "save_every")  # may change between invocations of one run
DIFFUSION_SECTIONS = ("data", "context", "diffusion")
PROMPT_DT_SECTIONS = ("data", "prompt_dt")


class RunDir:
    def __init__(self, root: Path):
        self.root = Path(root)

    @property
    def config(self) -> Path:
        return self.root / "config.json"

    @property
    def data(self) -> Path:
        return self.root / "data"

    def seed_dir(self, seed: int) -> Path:
        return self.root / f"seed_{seed}"

    def context_ckpt(self, seed: int) -> Path:
        return self.seed_dir(seed) / "context.safetensors"

    def diffusion_ckpt(self, seed: int) -> Path:
        return self.seed_dir(seed) / "diffusion.safetensors"

    def prompt_dt_ckpt(self, seed: int) -> Path:
        return self.seed_dir(seed) / "prompt_dt.safetensors"

    def state(self, seed: int, stage: str) -> Path:
        """The periodic training state of a stage in progress (removed when the stage is done)."""
        return self.seed_dir(seed) / f"{stage}.state.safetensors"

    def tb(self, name: str) -> Path:
        return self.root / "tb" / name

    def timings(self, tag: str = "") -> Path:
        return self.root / f"timings{'-' + tag if tag else ''}.json"

    def results(self, tag: str = "") -> tuple[Path, Path, Path]:
        suffix = f"-{tag}" if tag else ""
        return self.root / f"results{suffix}.json", self.root / f"report{suffix}.md", self.root / f"results{suffix}.csv"


def _locked(kind: str):
    """Run a stage under a StageLock: one process per (run, stage, seed or tag) at a time."""

    def deco(fn):
        @functools.wraps(fn)
        def wrapper(cfg, run, *args, **kwargs):
            if kind == "collect":
                path = run.root / "collect.lock"
            elif kind == "evaluate":
                tag = kwargs.get("tag", args[0] if args else "")
                path = run.root / f"evaluate{'-' + tag if tag else ''}.lock"
            else:
                path = run.seed_dir(kwargs.get("seed", args[0] if args else None)) / f"{kind}.lock"
            with StageLock(path, f"{kind} of {run.root}"):
                return fn(cfg, run, *args, **kwargs)

        return wrapper

    return deco


def config_diff(stored: dict, current: dict, prefix: str = "") -> list[str]:
    """'section.key: checkpoint A, config B' for every leaf that differs."""
    out = []
    for key in sorted(set(stored) | set(current)):
        a, b = stored.get(key, "<absent>"), current.get(key, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_diff(a, b, f"{prefix}{key}.")
        elif json.dumps(a) != json.dumps(b):
            out.append(f"{prefix}{key}: checkpoint {a!r}, config {b!r}")
    return out


def load_stage_checkpoint(cfg: Config, path: Path, kind: str, sections: tuple[str, ...]):
    """load_checkpoint, with the fields that differ named when the config does not match."""
    try:
        return load_checkpoint(path, kind, cfg.section_hash(*sections))
    except CheckpointError as e:
        if "another config" not in str(e):
            raise
        meta = read_meta(path)
        stored = meta.get("sections") or {n: meta[n] for n in sections if n in meta}
        current = {n: json.loads(json.dumps(cfg.section(n))) for n in stored}
        diff = config_diff(stored, current) or [f"env or a section not recorded in the checkpoint ({', '.join(sections)})"]
        raise CheckpointError(f"{path} was trained with another config; it differs in {'; '.join(diff)}") from None


def _stage_meta(kind: str, cfg: Config, seed: int, family, sections: tuple[str, ...], config_hash: str, t0: float, **extra) -> dict:
    """The JSON metadata every stage checkpoint carries: what made it, and with which config
    (`config_hash` = `cfg.section_hash(*sections)`, which the stage already computed)."""
    return {
        "kind": kind,
        "config_hash": config_hash,
        "env": cfg.env,
        "seed": seed,
        "obs_dim": family.obs_dim,
        "act_dim": family.act_dim,
        **extra,
        "sections": {n: cfg.section(n) for n in sections},
        "train_seconds": time.time() - t0,
    }


def _done(ckpt: Path, kind: str, cfg: Config, sections: tuple[str, ...], force: bool) -> bool:
    """True if `ckpt` exists and was made with this config; a checkpoint of another config is
    never silently overwritten (the run directory's config guard normally stops that earlier)."""
    if force or not ckpt.exists():
        return False
    try:
        load_stage_checkpoint(cfg, ckpt, kind, sections)
        return True
    except CheckpointError as e:
        raise CheckpointError(f"{e}. Use another --out, or --force to replace it") from None


def save_config(run: RunDir, cfg: Config, force: bool = False) -> None:
    """Write config.json; refuses to replace the config of an existing run with a different one."""
    if run.config.exists() and not force:
        a, b = load_config(run).to_json(), cfg.to_json()
        diff = [k for k in a if a[k] != b[k] and k not in RUNTIME_KEYS]
        if diff:
            raise ValueError(
                f"{run.root} already holds a run with another config (differs in: {', '.join(diff)}); "
                "use a new --out, `evaluate --tag` for planner settings, or --force to overwrite"
            )
    atomic_write_text(run.config, json.dumps(cfg.to_json(), indent=2))


def load_config(run: RunDir) -> Config:
    if not run.config.exists():
        raise FileNotFoundError(f"no config.json in {run.root}: start the run with `metadiffuser run` or `metadiffuser collect`")
    return config_from_json(json.loads(run.config.read_text()))


def family_of(cfg: Config):
    """The config's task family, using `data.experts_dir` for its experts when one is given."""
    family = get_family(cfg.env)
    if cfg.data.experts_dir:
        if not hasattr(family, "experts_dir"):
            raise ValueError(f"{cfg.env} has an analytic expert; data.experts_dir applies to the MuJoCo families")
        family.experts_dir = Path(cfg.data.experts_dir)
    return family


def method_name(cfg: Config) -> str:
    """beta = 1 never shows the model a context: that is the paper's UDiffuser."""
    if cfg.agent == "prompt-dt":
        return "prompt-dt"
    if cfg.diffusion.generator == "cvae":
        return "cvae-planner"
    return "udiffuser" if cfg.diffusion.beta >= 1.0 else "metadiffuser"


# --------------------------------------------------------------------------- collect
def collection_settings(cfg: Config, family) -> dict:
    """What a collection depends on, as it reads back from the data index (JSON: tuples become
    lists), so comparing it with a stored index finds matching data instead of re-collecting."""
    return json.loads(json.dumps({"family": family.describe(), "data": cfg.section("data")}))


@_locked("collect")
def collect(cfg: Config, run: RunDir, force: bool = False, log=print, progress: bool = True) -> None:
    family = family_of(cfg)
    settings = collection_settings(cfg, family)
    index = read_index(run.data)
    if index is not None and index.get("settings") == settings and not force:
        log(f"[collect] datasets in {run.data} match the config; skipping")
        return
    train, test = family.train_tasks(), family.test_tasks()
    t0 = time.time()
    policies, calib = make_behaviour_policies(family, train, cfg.data, seed=cfg.data.seed)
    jobs = [(t, q, cfg.data.episodes_per_task) for t in train for q in QUALITIES] + [
        (t, q, cfg.data.warm_start_episodes) for t in test for q in QUALITIES
    ]
    args = [(family, task, q, policies[q], n, cfg.data.seed + 100 * task.index + QUALITIES.index(q)) for task, q, n in jobs]
    datasets = _map_jobs(_collect_job, args, cfg.workers, desc="collect", progress=progress)
    save_collection(run.data, family, datasets, settings, extra={"calibration": calib})
    by_q = {q: np.mean([d.mean_return for d in datasets if d.quality == q]) for q in QUALITIES}
    log(f"[collect] {len(datasets)} datasets in {time.time() - t0:.1f}s; mean return " + ", ".join(f"{q} {v:.2f}" for q, v in by_q.items()))


def _collect_job(args):
    family, task, q, policy, n, seed = args
    return collect_task(family, task, q, policy, n, seed=seed)


def _map_jobs(fn, args: list, workers: int, desc: str, progress: bool) -> list:
    """[fn(a) for a in args], in order, over `workers` forked processes when workers > 1. Each
    job seeds itself, so the result does not depend on the number of workers."""
    if workers <= 1:
        return [fn(a) for a in tqdm(args, desc=desc, mininterval=1.0, disable=not progress)]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"), initializer=torch.set_num_threads, initargs=(1,)) as pool:
        return list(tqdm(pool.map(fn, args), total=len(args), desc=desc, mininterval=1.0, disable=not progress))


# --------------------------------------------------------------------------- pretrain
def _train_data(cfg: Config, run: RunDir):
    family = family_of(cfg)
    tasks = family.train_tasks()
    qualities = list(dict.fromkeys(("expert", *cfg.context.train_qualities)))
    by_q = {q: load_datasets(run.data, family, tasks, q) for q in qualities}
    return family, tasks, by_q


def _context_data(cfg: Config, family, by_q: dict, norms: TrajectoryNormalizers):
    """Context windows (grouped per task and quality) and target transitions of the train tasks."""
    n_tasks = len(by_q["expert"])
    groups = [[by_q[q][i] for q in cfg.context.train_qualities] for i in range(n_tasks)]
    return context_arrays(groups, norms, cfg.context.h, family.obs_dim, family.act_dim)


@contextmanager
def _training(cfg: Config, run: RunDir, seed: int, stage: str, section_hash: str, generator: torch.Generator, force: bool, progress: bool) -> Iterator[TrainRuntime]:
    """The runtime of one stage's training: its TensorBoard writer (closed afterwards) and its
    resumable state, started afresh with `force` and removed only when the body finished (it
    writes the stage's checkpoint), so a failure leaves the state to resume from."""
    state = run.state(seed, stage)
    if force:
        clear_state(state)
    writer = tb_writer(run.tb(f"seed_{seed}/{stage}"))
    try:
        yield TrainRuntime(generator, resolve_device(cfg.device), writer, progress, state, section_hash, cfg.save_every)
    finally:
        writer.close()
    clear_state(state)


@_locked("pretrain")
def pretrain(cfg: Config, run: RunDir, seed: int, force: bool = False, log=print, progress: bool = True) -> None:
    ckpt = run.context_ckpt(seed)
    h = cfg.section_hash(*CONTEXT_SECTIONS)
    if _done(ckpt, "context", cfg, CONTEXT_SECTIONS, force):
        log(f"[pretrain] {ckpt} matches the config; skipping")
        return
    family, tasks, by_q = _train_data(cfg, run)
    norms = fit_normalizers([ds for q in by_q for ds in by_q[q]])
    windows, trans = _context_data(cfg, family, by_q, norms)
    t0 = time.time()
    fixed_z = gt_contexts(family, tasks, cfg.context.z_dim) if cfg.context.encoder == "gt" else None
    with _training(cfg, run, seed, "context", h, seed_everything(seed), force, progress) as rt:
        model = pretrain_context(cfg.context, windows, trans, family.obs_dim, family.act_dim, rt, fixed_z)
        meta = _stage_meta("context", cfg, seed, family, CONTEXT_SECTIONS, h, t0, context=asdict(cfg.context))
        save_checkpoint(ckpt, {**module_tensors(model, "model"), **norms.state_dict()}, meta)
    log(f"[pretrain] seed {seed}: {time.time() - t0:.1f}s -> {ckpt}")


def load_context(cfg: Config, run: RunDir, seed: int, device: torch.device) -> tuple[ContextModel, TrajectoryNormalizers]:
    tensors, meta = load_stage_checkpoint(cfg, run.context_ckpt(seed), "context", CONTEXT_SECTIONS)
    c = cfg.context
    model = ContextModel(meta["obs_dim"], meta["act_dim"], c.h, c.z_dim, c.enc_hidden, c.model_hidden, c.encoder)
    load_module(model, tensors, "model")
    return model.to(device).eval(), TrajectoryNormalizers.from_state_dict(tensors)


# --------------------------------------------------------------------------- train
@_locked("train")
def train(cfg: Config, run: RunDir, seed: int, force: bool = False, log=print, progress: bool = True) -> None:
    ckpt = run.diffusion_ckpt(seed)
    h = cfg.section_hash(*DIFFUSION_SECTIONS)
    if _done(ckpt, "diffusion", cfg, DIFFUSION_SECTIONS, force):
        log(f"[train] {ckpt} matches the config; skipping")
        return
    device = resolve_device(cfg.device)
    context, norms = load_context(cfg, run, seed, device)
    family, tasks, by_q = _train_data(cfg, run)
    plans = plan_arrays(by_q["expert"], norms, cfg.diffusion.horizon, family.obs_dim)
    windows, _ = _context_data(cfg, family, by_q, norms)
    gen = seed_everything(seed + 1)
    n_q = len(cfg.context.train_qualities)
    per_q = -(-cfg.diffusion.z_bank // n_q)
    if cfg.context.encoder == "gt":
        z_bank = gt_contexts(family, tasks, cfg.context.z_dim)[:, None].expand(-1, cfg.diffusion.z_bank, -1).contiguous()
    else:
        bank = []
        for i in range(len(tasks)):
            zs = []
            for q in range(n_q):  # contexts from each quality alone, as the test tasks' warm-start data will be
                zs.append(encode_task_windows(context, windows.group(i * n_q + q), cfg.diffusion.z_windows, gen, n_sets=per_q).cpu())
            bank.append(torch.cat(zs)[: cfg.diffusion.z_bank])
        z_bank = torch.stack(bank)
    t0 = time.time()
    with _training(cfg, run, seed, "diffusion", h, gen, force, progress) as rt:
        args = (cfg.diffusion, plans, z_bank, family.obs_dim, family.act_dim, rt)
        model = train_cvae(*args) if cfg.diffusion.generator == "cvae" else train_diffusion(*args)[0]
        meta = _stage_meta("diffusion", cfg, seed, family, DIFFUSION_SECTIONS, h, t0, z_dim=cfg.context.z_dim, diffusion=asdict(cfg.diffusion))
        save_checkpoint(ckpt, {**module_tensors(model, "ema"), **norms.state_dict()}, meta)
    log(f"[train] seed {seed}: {time.time() - t0:.1f}s -> {ckpt}")


def load_planner(cfg: Config, run: RunDir, seed: int, device: torch.device) -> Planner:
    context, norms = load_context(cfg, run, seed, device)
    tensors, meta = load_stage_checkpoint(cfg, run.diffusion_ckpt(seed), "diffusion", DIFFUSION_SECTIONS)
    d = cfg.diffusion
    if d.generator == "cvae":
        cvae = PlanCVAE(d.horizon, meta["obs_dim"], meta["act_dim"], meta["z_dim"], d.cvae_latent, d.cvae_hidden)
        load_module(cvae, tensors, "ema")
        return CVAEPlanner(cvae.to(device).eval(), norms, context, cfg.planner, meta["obs_dim"], meta["act_dim"])
    model = build_unet(cfg.diffusion, meta["obs_dim"], meta["act_dim"], meta["z_dim"])
    load_module(model, tensors, "ema")
    model = model.to(device).eval()
    diffusion = GaussianDiffusion(d.n_steps, d.schedule, d.predict_epsilon)
    return Planner(
        model, diffusion, norms, context, cfg.planner, meta["obs_dim"], meta["act_dim"], conditional=method_name(cfg) == "metadiffuser", uncond_trained=d.beta > 0
    )


# --------------------------------------------------------------------------- Prompt-DT (baseline)
@_locked("prompt_dt")
def train_prompt_dt_stage(cfg: Config, run: RunDir, seed: int, force: bool = False, log=print, progress: bool = True) -> None:
    """The Prompt-DT baseline on the training tasks' expert trajectories (its `train` stage)."""
    ckpt = run.prompt_dt_ckpt(seed)
    h = cfg.section_hash(*PROMPT_DT_SECTIONS)
    if _done(ckpt, "prompt-dt", cfg, PROMPT_DT_SECTIONS, force):
        log(f"[train] {ckpt} matches the config; skipping")
        return
    family = family_of(cfg)
    expert = load_datasets(run.data, family, family.train_tasks(), "expert")
    obs_norm = fit_normalizers(expert).obs
    returns = np.array([e.episode_return for ds in expert for e in ds.episodes])
    scale = float(max(np.abs(returns).max(), 1e-6))
    segments = Segments.from_datasets(expert, obs_norm, scale)
    model = PromptDT(family.obs_dim, family.act_dim, cfg.prompt_dt, family.episode_length)
    t0 = time.time()
    with _training(cfg, run, seed, "prompt_dt", h, seed_everything(seed + 2), force, progress) as rt:
        model = train_prompt_dt(cfg.prompt_dt, segments, len(expert), model, rt)
        # a fixed target return, as the original's per-env constant
        meta = _stage_meta("prompt-dt", cfg, seed, family, PROMPT_DT_SECTIONS, h, t0, max_ep_len=family.episode_length, return_scale=scale, target_return=float(returns.max()))
        save_checkpoint(ckpt, {**module_tensors(model, "model"), **obs_norm.state_dict("obs")}, meta)
    log(f"[train] prompt-dt seed {seed}: {time.time() - t0:.1f}s -> {ckpt}")


class PromptDTAgent:
    """A trained Prompt-DT and what its policy needs at meta-test time."""

    def __init__(self, model: PromptDT, obs_norm: Normalizer, meta: dict):
        self.model, self.obs_norm, self.meta = model, obs_norm, meta

    def policy(self, warm: list, episodes_per_task: int, generator: torch.Generator) -> PromptDTPolicy:
        scale = self.meta["return_scale"]
        prompts = warm_start_prompts(warm, episodes_per_task, self.obs_norm, scale, self.model.prompt_len, generator)
        return PromptDTPolicy(self.model, self.obs_norm, prompts, self.meta["target_return"], scale)


def load_prompt_dt(cfg: Config, run: RunDir, seed: int, device: torch.device) -> PromptDTAgent:
    tensors, meta = load_stage_checkpoint(cfg, run.prompt_dt_ckpt(seed), "prompt-dt", PROMPT_DT_SECTIONS)
    model = PromptDT(meta["obs_dim"], meta["act_dim"], cfg.prompt_dt, meta["max_ep_len"])
    load_module(model, tensors, "model")
    return PromptDTAgent(model.to(device).eval(), Normalizer.from_state_dict(tensors, "obs"), meta)


def load_agent(cfg: Config, run: RunDir, seed: int, device: torch.device):
    """What `evaluate` rolls out: a Planner (MetaDiffuser, its ablations, CVAE) or Prompt-DT."""
    return load_prompt_dt(cfg, run, seed, device) if cfg.agent == "prompt-dt" else load_planner(cfg, run, seed, device)


def trained_sections(cfg: Config) -> tuple[str, ...]:
    return PROMPT_DT_SECTIONS if cfg.agent == "prompt-dt" else DIFFUSION_SECTIONS


# --------------------------------------------------------------------------- evaluate
@_locked("evaluate")
def evaluate(cfg: Config, run: RunDir, tag: str = "", log=print, progress: bool = True) -> list[dict]:
    family = family_of(cfg)
    test = family.test_tasks()
    device = resolve_device(cfg.device)
    E = cfg.eval.episodes_per_task
    with_success = getattr(family, "reports_success", False)
    oracle_success = np.zeros((len(test), E), dtype=bool)
    oracle = run_episodes(family, test, oracle_policy(family, test, E), E, seed=0, success=oracle_success)
    method = method_name(cfg)
    records, timings = [], []
    warm = {q: load_datasets(run.data, family, test, q) for q in cfg.eval.warm_starts}
    # finished (seed, warm-start) evaluations of an interrupted call are kept and skipped
    partial_path = run.root / f"evaluate{'-' + tag if tag else ''}.partial.json"
    key = {"eval": asdict(cfg.eval), "planner": asdict(cfg.planner), "hash": cfg.section_hash(*trained_sections(cfg))}
    done = {}
    if partial_path.exists():
        partial = json.loads(partial_path.read_text())
        if partial.get("key") == json.loads(json.dumps(key)):
            done = {(e["record"]["seed"], e["record"]["warm_start"]): e for e in partial["done"]}
    for seed in cfg.seeds:
        planner = None
        for q in cfg.eval.warm_starts:
            if (seed, q) in done:
                records.append(done[(seed, q)]["record"])
                timings.append(done[(seed, q)]["timing"])
                log(f"[evaluate] seed {seed} {q:>6}: kept from the interrupted evaluation")
                continue
            if planner is None:
                planner = load_agent(cfg, run, seed, device)
            gen = seed_everything(10_000 + 1000 * seed + QUALITIES.index(q))
            succ = np.zeros((len(test), E), dtype=bool)
            rets, ms = meta_test(cfg, family, planner, warm[q], seed, gen, desc=f"eval seed {seed} {q}" if progress else None, success=succ)
            extra = {"success_rate": float(succ.mean()), "oracle_success_rate": float(oracle_success.mean())} if with_success else {}
            rec = make_record(cfg.env, method, q, seed, rets, oracle, per_task=rets.mean(1).tolist(), planner=asdict(cfg.planner), **extra)
            records.append(rec)
            timings.append({"seed": seed, "warm_start": q, "ms_per_step": ms})
            done[(seed, q)] = {"record": rec, "timing": timings[-1]}
            atomic_write_text(partial_path, json.dumps({"key": key, "done": list(done.values())}, indent=2))
            log(f"[evaluate] seed {seed} {q:>6}: {rec['mean_return']:.3f} +- {rec['std_return']:.3f} (oracle {rec['oracle_return']:.3f}), {ms:.1f} ms/step")
    # wall-clock numbers live apart from the results, so equal seeds give identical results.json
    atomic_write_text(run.timings(tag), json.dumps(timings, indent=2))
    partial_path.unlink(missing_ok=True)
    write_report(cfg, run, records, tag)
    return records


def test_contexts(cfg: Config, family, planner: Planner, warm: list, gen: torch.Generator) -> torch.Tensor:
    """[n_test, z_dim]: each test task's z from its warm-start data (or its true parameters
    for `context.encoder = gt`)."""
    if cfg.context.encoder == "gt":
        return gt_contexts(family, [ds.task for ds in warm], cfg.context.z_dim).to(planner.device)
    return infer_contexts(planner.context, warm, planner.norms, cfg.eval.context_windows, family.obs_dim, family.act_dim, gen)


def meta_test(
    cfg: Config, family, planner, warm: list, seed: int, gen: torch.Generator, desc: str | None = None, success: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """Returns [n_test, E] of `planner` (a Planner or a PromptDTAgent) on the test tasks, given
    the `warm` datasets (contexts, or prompts), and its milliseconds per env step (all episodes
    in one batch)."""
    E = cfg.eval.episodes_per_task
    if isinstance(planner, PromptDTAgent):
        policy = TimedPolicy(planner.policy(warm, E, gen))
    else:
        z = test_contexts(cfg, family, planner, warm, gen)
        policy = TimedPolicy(ReplanningPolicy(planner, z.repeat_interleave(E, dim=0), gen))
    rets = run_episodes(family, family.test_tasks(), policy, E, seed=1000 * seed, desc=desc, success=success)
    return rets, policy.ms_per_call


def write_report(cfg: Config, run: RunDir, records: list[dict], tag: str = "") -> str:
    rpath, mpath, cpath = run.results(tag)
    write_results(rpath, records)
    rows = summarize(records)
    table = markdown_table(rows, summary_columns(rows))
    atomic_write_text(cpath, csv_table(rows, summary_columns(rows)))
    timing = json.loads(run.timings(tag).read_text()) if run.timings(tag).exists() else []
    ms = float(np.mean([t["ms_per_step"] for t in timing])) if timing else float("nan")
    text = (
        f"# MetaDiffuser results: {cfg.env}{' (' + tag + ')' if tag else ''}\n\n"
        f"Preset `{cfg.preset}`, seeds {list(cfg.seeds)}, {cfg.eval.episodes_per_task} episodes per test task "
        f"and seed, {len(family_of(cfg).test_tasks())} test tasks. Mean and std over tasks, episodes and seeds.\n\n"
        f"{table}\n\nPlanner: {cfg.planner.solver}, {ms:.1f} ms per env step (all test episodes in one batch).\n\n"
        f"Config: `config.json` in this folder; per-record planner settings in `{rpath.name}`.\n"
    )
    atomic_write_text(mpath, text)
    return table


def reuse_from(src: Path, run: RunDir, cfg: Config, log=print) -> None:
    """Copy another run's datasets and context models into `run` where they match this config
    (data: same collection settings; context: same data + context hash), so that e.g. a
    UDiffuser or ablation run trains only what differs."""
    import shutil

    src_run = RunDir(src)
    if not src_run.config.exists():
        raise FileNotFoundError(f"--reuse {src}: no run there (no config.json)")
    index = read_index(src_run.data)
    if index is not None and index.get("settings") == collection_settings(cfg, family_of(cfg)) and read_index(run.data) is None:
        shutil.copytree(src_run.data, run.data, dirs_exist_ok=True)
        log(f"[reuse] datasets from {src_run.data}")
    h = cfg.section_hash(*CONTEXT_SECTIONS)
    for seed in cfg.seeds:
        ckpt = src_run.context_ckpt(seed)
        if ckpt.exists() and not run.context_ckpt(seed).exists():
            try:
                load_checkpoint(ckpt, "context", h)
            except CheckpointError:
                continue
            run.seed_dir(seed).mkdir(parents=True, exist_ok=True)
            shutil.copy2(ckpt, run.context_ckpt(seed))
            shutil.copy2(ckpt.with_suffix(".json"), run.context_ckpt(seed).with_suffix(".json"))
            log(f"[reuse] context model of seed {seed} from {ckpt}")


def run_all(cfg: Config, out: Path, force: bool = False, log=print, progress: bool = True, reuse: Path | None = None) -> list[dict]:
    run = RunDir(out)
    set_threads(cfg.threads)
    save_config(run, cfg, force=force)
    if reuse is not None:
        reuse_from(reuse, run, cfg, log)
    collect(cfg, run, force=force, log=log, progress=progress)
    for seed in cfg.seeds:
        if cfg.agent == "prompt-dt":
            train_prompt_dt_stage(cfg, run, seed, force=force, log=log, progress=progress)
            continue
        pretrain(cfg, run, seed, force=force, log=log, progress=progress)
        train(cfg, run, seed, force=force, log=log, progress=progress)
    return evaluate(cfg, run, log=log, progress=progress)


def open_run(path: Path, seed: int, device: str = "cpu"):
    """(run, config, family, context model, normalisers) of an existing run: what tools that
    inspect a trained run (bench/) start from."""
    run = RunDir(path)
    cfg = load_config(run)
    context, norms = load_context(cfg, run, seed, resolve_device(device))
    return run, cfg, family_of(cfg), context, norms


def check_data(run: RunDir) -> None:
    if read_index(run.data) is None:
        raise DatasetError(f"no datasets in {run.data}; run `metadiffuser collect --out {run.root}` first")
