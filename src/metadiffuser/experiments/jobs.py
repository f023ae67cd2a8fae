"""An experiment as a graph of jobs, and the executors that run it.

    prepare   <run>           config guard, datasets (copied from the base run where they match, else collected)
    train     <run> seed s S  one training stage S of the agent for one seed (pretrain, train), after the
                              seed's previous stage (the first after prepare <run>); an arm that reuses the
                              base run copies the base's context model of seed s first, so its first stage
                              comes after the base's pretrain of seed s, not after the base's whole training
                              (the base's diffusion and an arm's run side by side on two workers)
    evaluate  <run> [tag] seed s   meta-test of seed s into the run's evaluation cache (tag: an eval-only
                              arm of the base run); after seed s's last train job, so seeds are
                              evaluated side by side as soon as each is trained
    evaluate  <run> [tag]     gathers every seed's records from the cache into results[-tag].json; after
                              every evaluate <run> [tag] seed s

Every job calls the pipeline's own stages, which skip outputs that match the config, take the
stage's lock, and resume from a stage's saved state, so a job that is run twice, or retried after
its worker died, ends as if it had run once. The results do not depend on the executor: each stage
seeds itself from (seed, stage) and sets its thread count from the config.

    LocalExecutor   the jobs in order, in this process (the default)
    RayExecutor     one Ray task per job with declared resources, dependencies as Ray object refs
                    (`pip install -e ".[ray]"`); a task whose worker dies is retried (max_retries)

The run directories must be on a filesystem every worker sees (a shared disk on a cluster).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from pathlib import Path

from metadiffuser import pipeline
from metadiffuser.config import RUNTIME_KEYS, Config, identity_diff
from metadiffuser.config_compat import planner_identity
from metadiffuser.evaluation.cache import cached_seeds
from metadiffuser.evaluation.report import read_results
from metadiffuser.methods.registry import agent_of
from metadiffuser.runs import RunDir, load_config, reuse_from, save_config
from metadiffuser.runtime import Log, set_threads


@dataclass(frozen=True)
class Job:
    kind: str  # prepare | train | evaluate
    cfg: Config
    run: Path
    seed: int | None = None
    tag: str = ""
    reuse: Path | None = None  # the base run whose datasets / context models this run copies
    deps: tuple[str, ...] = ()  # keys of the jobs that must finish first
    stage: str = ""  # train: the agent's stage this job runs ("": every stage, in order)

    @property
    def key(self) -> str:
        if self.kind == "train":
            return f"train {self.run} seed {self.seed}{' ' + self.stage if self.stage else ''}"
        if self.kind == "evaluate":
            return f"evaluate {self.run}{' tag ' + self.tag if self.tag else ''}{'' if self.seed is None else f' seed {self.seed}'}"
        return f"{self.kind} {self.run}"


def have_results(path: Path, cfg: Config) -> bool:
    """results at `path` cover every seed and warm-start of `cfg` with its planner settings."""
    if not path.exists():
        return False
    recs = read_results(path)
    want = {(s, q) for s in cfg.seeds for q in cfg.eval.warm_starts}
    planner = planner_identity(json.loads(json.dumps(cfg.to_json()["planner"])))  # as results.json stores it (tuples as lists)
    got = {(r["seed"], r["warm_start"]) for r in recs if r.get("planner") is not None and planner_identity(r["planner"]) == planner}
    return want <= got


EVAL_ONLY = ("planner", "eval", *RUNTIME_KEYS)  # what an evaluation may change without retraining
EVAL_SECTIONS = ("planner", "eval")


def eval_only(base: Config, cfg: Config) -> bool:
    """cfg trains exactly what base trains (it may evaluate differently)."""
    return not [k for k in identity_diff(base, cfg) if k not in EVAL_ONLY]


def settings_diff(stored: Config, cfg: Config) -> list[tuple[str, str]]:
    """(field, cfg's value as text) for each planner / evaluation field in which cfg differs from stored."""
    a, b = stored.to_json(), cfg.to_json()
    out = []
    for sec in EVAL_SECTIONS:
        for k in sorted(b[sec]):
            if a[sec].get(k) != b[sec][k]:
                v = b[sec][k]
                out.append((k, "+".join(map(str, v)) if isinstance(v, list | tuple) else str(v)))
    return out


def settings_tag(stored: Config, cfg: Config) -> str:
    """A results tag named for the planner / evaluation settings in which cfg differs from stored
    ("" where none does), e.g. "sample_steps-10.solver-ddim"; long ones end in a hash instead."""
    b = cfg.to_json()
    tag = "".join(c if c.isalnum() or c in "._+-" else "_" for c in ".".join(f"{k}-{v}" for k, v in settings_diff(stored, cfg)))
    if len(tag) > 60:
        digest = hashlib.sha256(json.dumps({s: b[s] for s in EVAL_SECTIONS}, sort_keys=True).encode()).hexdigest()[:8]
        tag = f"{tag[:50]}.{digest}"
    return tag


def split_evaluation(cfg: Config, root: Path) -> tuple[Config, str]:
    """(the config to train with, the results tag to evaluate under). A run directory that already
    holds a run which trains what cfg trains keeps its own planner / evaluation settings, and cfg's
    other ones become a tagged evaluation of it (so `experiment ... --planner.solver ddim` re-evaluates
    finished runs instead of being refused); anywhere else cfg is used as it is, untagged."""
    run = RunDir(root)
    if not run.config.exists():
        return cfg, ""
    stored = load_config(run)
    if not eval_only(stored, cfg):
        return cfg, ""  # the config guard names the difference when the job runs
    tag = settings_tag(stored, cfg)
    return (replace(cfg, planner=stored.planner, eval=stored.eval), tag) if tag else (cfg, "")


def stage_names(cfg: Config) -> tuple[str, ...]:
    """The training stages of cfg's agent, in order (each a train job per seed)."""

    return tuple(name for name, _ in agent_of(cfg).stages)


CONTEXT_STAGE = "pretrain"  # the base's stage that writes the context model an arm copies


def train_job_keys(cfg: Config, root: Path, seed: int) -> tuple[str, ...]:
    """The keys of one seed's train jobs of run `root`, in stage order."""
    return tuple(Job("train", cfg, root, seed=seed, stage=name).key for name in stage_names(cfg))


def context_job_key(cfg: Config, root: Path, seed: int) -> str:
    """The train job after which run `root` holds seed's context model (its pretrain stage; its last
    stage for an agent without one)."""
    names = stage_names(cfg)
    return Job("train", cfg, root, seed=seed, stage=CONTEXT_STAGE if CONTEXT_STAGE in names else names[-1]).key


def run_jobs(cfg: Config, root: Path, reuse: Path | None = None, base: tuple[Config, Path] | None = None) -> list[Job]:
    """The jobs of one run directory: prepare, one train job per seed and stage, evaluate (tagged
    when the directory's run evaluates with other settings: `split_evaluation`). `base`: the run
    (its config and directory) whose datasets and context models this one copies: its prepare comes
    before this prepare, its pretrain of seed s before this run's first stage of seed s."""
    train_cfg, tag = split_evaluation(cfg, root)
    prepare = Job("prepare", train_cfg, root, reuse=reuse, deps=(Job("prepare", base[0], base[1]).key,) if base else ())
    trains: list[Job] = []
    for s in cfg.seeds:
        after = (prepare.key,) + ((context_job_key(base[0], base[1], s),) if base else ())
        for name in stage_names(train_cfg):
            job = Job("train", train_cfg, root, seed=s, reuse=reuse, deps=after, stage=name)
            trains.append(job)
            after = (job.key,)
    last_train = {t.seed: t.key for t in trains if t.seed is not None}  # stage order: each seed's last stage wins
    return [prepare, *trains, *evaluation_jobs(cfg, root, tag, last_train)]


def evaluation_jobs(cfg: Config, root: Path, tag: str, trained: dict[int, str]) -> list[Job]:
    """One evaluate job per seed (after `trained[seed]`, the key of that seed's last train job),
    then the one that gathers them into the results file."""
    per_seed = [Job("evaluate", cfg, root, seed=s, tag=tag, deps=(trained[s],)) for s in cfg.seeds]
    return [*per_seed, Job("evaluate", cfg, root, tag=tag, deps=tuple(j.key for j in per_seed))]


def with_cached_seeds(cfg: Config, run: RunDir) -> Config:
    """cfg with the run's other seeds added whose evaluations with cfg's settings are all cached:
    the gathering job writes them into the results file too, so an experiment run with `--arm-seeds 0`
    on an arm trained and evaluated at 3 seeds (or under a new tag that the evaluation cache already
    covers) tabulates all 3 instead of overwriting the file with one."""
    extra = [s for s in cached_seeds(cfg, run, agent_of(cfg).sections) if s not in cfg.seeds]
    return replace(cfg, seeds=tuple(sorted((*cfg.seeds, *extra)))) if extra else cfg


def tagged_evaluation(cfg: Config, base: Path, tag: str) -> list[Job]:
    """An eval-only arm: the base run's models with other planner / evaluation settings."""
    return evaluation_jobs(cfg, base, tag, {s: train_job_keys(cfg, base, s)[-1] for s in cfg.seeds})


def execute(job: Job, log: Log = print, progress: bool = True) -> str:
    """Run one job (in whatever process); returns its key."""

    set_threads(job.cfg.threads)
    run = RunDir(job.run)
    if job.kind == "prepare":
        save_config(run, job.cfg)
        if job.reuse is not None:
            reuse_from(job.reuse, run, replace(job.cfg, seeds=()), log)  # the datasets only
        pipeline.collect(job.cfg, run, log=log, progress=progress)
    elif job.kind == "train":
        assert job.seed is not None
        if job.reuse is not None:
            reuse_from(job.reuse, run, replace(job.cfg, seeds=(job.seed,)), log)  # this seed's context model
        if job.stage:
            pipeline.train_stage(job.cfg, run, job.seed, job.stage, log=log, progress=progress)
        else:
            pipeline.train_seed(job.cfg, run, job.seed, log=log, progress=progress)
    elif job.kind == "evaluate" and job.seed is not None:
        if not have_results(run.results(job.tag)[0], replace(job.cfg, seeds=(job.seed,))):
            pipeline.evaluate_seed(job.cfg, run, job.seed, tag=job.tag, log=log, progress=progress)
    elif job.kind == "evaluate":
        cfg = with_cached_seeds(job.cfg, run)
        if not have_results(run.results(job.tag)[0], cfg):
            pipeline.evaluate(cfg, run, tag=job.tag, log=log, progress=progress)
    else:
        raise ValueError(f"unknown job kind {job.kind!r}")
    return job.key


def check_graph(jobs: list[Job]) -> None:
    """Every dependency names an earlier job (so the list is in a valid order) and keys are unique."""
    seen: set[str] = set()
    for job in jobs:
        missing = [d for d in job.deps if d not in seen]
        if missing:
            raise ValueError(f"job {job.key!r} depends on {missing}, which come later or not at all")
        if job.key in seen:
            raise ValueError(f"two jobs have the key {job.key!r}")
        seen.add(job.key)


class LocalExecutor:
    """The jobs one after another in this process, in the (dependency-respecting) list order."""

    def run(self, jobs: list[Job], log: Log = print, progress: bool = True) -> None:
        check_graph(jobs)
        for job in jobs:
            execute(job, log, progress)


@dataclass(frozen=True)
class RayExecutor:
    """One Ray task per job. `address`: an existing cluster ("auto", "ray://host:10001"); None
    starts a local one (or joins the one already initialised in this process)."""

    address: str | None = None
    num_cpus: float = 1.0
    num_gpus: float = 0.0
    max_retries: int = 3

    def run(self, jobs: list[Job], log: Log = print, progress: bool = True) -> None:
        try:
            import ray
        except ImportError:
            raise ImportError('--executor ray needs Ray: pip install -e ".[ray]"') from None
        check_graph(jobs)
        if not ray.is_initialized():
            ray.init(address=self.address, log_to_driver=True)
        task = ray.remote(num_cpus=self.num_cpus, num_gpus=self.num_gpus, max_retries=self.max_retries)(_ray_job)
        refs: dict = {}
        for job in jobs:
            refs[job.key] = task.remote(job, *(refs[d] for d in job.deps))
        for key in ray.get(list(refs.values())):
            log(f"[ray] done: {key}")


def _ray_job(job: Job, *done_deps: str) -> str:
    """A Ray task: its arguments after `job` are the finished dependencies' keys (Ray passes a
    task only once every object ref it was given is ready)."""
    return execute(job, log=print, progress=False)
