"""The pipeline's stages over one run directory (layout: `metadiffuser.runs`).

    collect      expert / medium / random datasets of every task
    <training>   the config's agent's stages per seed (methods.registry: pretrain + train for the
                 planner, train for Prompt-DT, ...)
    evaluate     meta-test on the test tasks for each warm-start quality -> results.json, report.md

A stage whose output exists and was made with the same config is skipped, so an interrupted
`run` resumes at the first unfinished stage; `force=True` redoes it.
"""

from __future__ import annotations

import functools
import json
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from metadiffuser.checkpoint import atomic_write_text
from metadiffuser.config import Config
from metadiffuser.data.collect import collect_task, make_behaviour_policies
from metadiffuser.data.episodes import QUALITIES, DatasetError
from metadiffuser.data.storage import load_datasets, read_index, save_collection, write_collect_timing
from metadiffuser.evaluation.agent import meta_test
from metadiffuser.evaluation.cache import EvaluationCache, evaluation_keys
from metadiffuser.evaluation.report import csv_table, make_record, markdown_table, report_markdown, summarize, summary_columns, write_results
from metadiffuser.evaluation.rollout import oracle_policy, run_episodes
from metadiffuser.methods.registry import agent_of, load_agent, method_name
from metadiffuser.resume import StageLock
from metadiffuser.runs import RunDir, collection_settings, family_of, locked, reuse_from, save_config
from metadiffuser.runtime import Log, resolve_device, seed_everything, set_threads


# --------------------------------------------------------------------------- collect
@locked("collect")
def collect(cfg: Config, run: RunDir, force: bool = False, log: Log = print, progress: bool = True) -> None:
    family = family_of(cfg)
    settings = collection_settings(cfg, family)
    index = read_index(run.data)
    if index is not None and index.get("settings") == settings and not force:
        log(f"[collect] datasets in {run.data} match the config; skipping")
        return
    if index is not None and not force:
        _refuse_stale_models(run, index.get("settings", {}), settings)
    train, test = family.train_tasks(), family.test_tasks()
    t0 = time.time()
    policies, calib = make_behaviour_policies(family, train, cfg.data, seed=cfg.data.seed)
    jobs = [(t, q, cfg.data.episodes_per_task) for t in train for q in QUALITIES] + [(t, q, cfg.data.warm_start_episodes) for t in test for q in QUALITIES]
    args = [(family, task, q, policies[q], n, cfg.data.seed + 100 * task.index + QUALITIES.index(q)) for task, q, n in jobs]
    datasets = _map_jobs(_collect_job, args, cfg.workers, desc="collect", progress=progress)
    save_collection(run.data, family, datasets, settings, extra={"calibration": calib})
    write_collect_timing(run.data, time.time() - t0, max(1, cfg.workers))
    by_q = {q: np.mean([d.mean_return for d in datasets if d.quality == q]) for q in QUALITIES}
    log(f"[collect] {len(datasets)} datasets in {time.time() - t0:.1f}s; mean return " + ", ".join(f"{q} {v:.2f}" for q, v in by_q.items()))


def _refuse_stale_models(run: RunDir, stored: dict, settings: dict) -> None:
    """Refuse to replace a run's data when only the family changed (its experts, its simulator
    settings) and models trained on the old data are there: their config hashes do not see the
    family, so they would be taken for models of the new data."""
    if stored.get("data") != settings["data"] or not any(run.root.glob("seed_*/*.safetensors")):
        return  # a data-config change retrains everything after it; without models nothing is stale
    old, new = stored.get("family", {}), settings["family"]
    changed = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
    raise DatasetError(
        f"{run.data} was collected with other {changed} of {new.get('name')} (e.g. a newly shipped expert), and {run.root} "
        "holds models trained on it: collect into a new run (--out), or pass --force to replace the data (then retrain)"
    )


def _collect_job(args):
    family, task, q, policy, n, seed = args
    return collect_task(family, task, q, policy, n, seed=seed)


def _map_jobs(fn, args: list, workers: int, desc: str, progress: bool) -> list:
    """[fn(a) for a in args], in order, over `workers` forked processes when workers > 1. Each
    job seeds itself, so the result does not depend on the number of workers."""
    if workers <= 1:
        return [fn(a) for a in tqdm(args, desc=desc, mininterval=1.0, disable=not progress)]

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"), initializer=torch.set_num_threads, initargs=(1,)) as pool:
        return list(tqdm(pool.map(fn, args), total=len(args), desc=desc, mininterval=1.0, disable=not progress))


# --------------------------------------------------------------------------- train
def train_seed(cfg: Config, run: RunDir, seed: int, force: bool = False, log: Log = print, progress: bool = True) -> None:
    """Every training stage of the config's agent for one seed, in order."""
    for _, stage in agent_of(cfg).stages:
        stage(cfg, run, seed, force=force, log=log, progress=progress)


def train_stage(cfg: Config, run: RunDir, seed: int, name: str, force: bool = False, log: Log = print, progress: bool = True) -> None:
    """One named training stage of the config's agent for one seed (an experiment's job)."""
    agent = agent_of(cfg)
    stage = agent.stage(name)
    if stage is None:
        raise ValueError(f"agent {agent.name!r} has no training stage {name!r}; its stages: {', '.join(n for n, _ in agent.stages)}")
    stage(cfg, run, seed, force=force, log=log, progress=progress)


# --------------------------------------------------------------------------- evaluate
class _MetaTest:
    """What every seed's meta-test shares: the test tasks, the Oracle's return on them and the
    warm-start datasets, made on first use, so a seed whose evaluations are all cached costs none."""

    def __init__(self, cfg: Config, run: RunDir):
        self.cfg, self.run = cfg, run
        self.family = family_of(cfg)
        self.test = self.family.test_tasks()

    @functools.cached_property
    def oracle(self) -> tuple[np.ndarray, np.ndarray]:
        E = self.cfg.eval.episodes_per_task
        success = np.zeros((len(self.test), E), dtype=bool)
        returns = run_episodes(self.family, self.test, oracle_policy(self.family, self.test, E), E, seed=0, success=success)
        return returns, success

    @functools.cached_property
    def warm(self) -> dict:
        return {q: load_datasets(self.run.data, self.family, self.test, q) for q in self.cfg.eval.warm_starts}


def _check_snapshot(cfg: Config) -> None:
    if cfg.eval.snapshot and not agent_of(cfg).keeps_snapshots:
        raise ValueError(f"--eval.snapshot evaluates a plan generator kept during training; agent {cfg.agent!r} keeps no snapshots")


def _seed_lock(run: RunDir, seed: int, tag: str, log: Log) -> StageLock:
    """Waits where another process evaluates the same seed (an experiment's job beside a hand-run
    `evaluate`): afterwards its records are in the cache, and this one takes them from there."""
    return StageLock(run.evaluate_lock(tag, seed), f"the evaluation of seed {seed} of {run.root}", wait=True, log=log)


def _evaluate_one_seed(cfg: Config, run: RunDir, seed: int, tag: str, shared: _MetaTest, log, progress: bool) -> tuple[list[dict], list[dict]]:
    """(records, timings) of one seed for each warm start: from the evaluation cache where the same
    models and settings were evaluated before, else by meta-testing (and then cached)."""
    with _seed_lock(run, seed, tag, log):
        cache = EvaluationCache(run.root / "evaluations.json")  # read now: another process may have filled it
        keys = evaluation_keys(cfg, run, seed, agent_of(cfg).sections)
        records, timings, agent = [], [], None
        E = cfg.eval.episodes_per_task
        for q in cfg.eval.warm_starts:
            if (kept := cache.get(keys[q])) is not None:
                records.append(kept["record"])
                timings.append(kept["timing"])
                log(f"[evaluate] seed {seed} {q:>6}: kept from an earlier evaluation of the same models and settings")
                continue
            if agent is None:
                agent = load_agent(cfg, run, seed, resolve_device(cfg.device))
            oracle, oracle_success = shared.oracle
            gen = seed_everything(10_000 + 1000 * seed + QUALITIES.index(q))
            succ = np.zeros((len(shared.test), E), dtype=bool)
            t0 = time.perf_counter()
            rets, ms = meta_test(shared.family, agent, shared.warm[q], E, seed, gen, desc=f"eval seed {seed} {q}" if progress else None, success=succ)
            seconds = time.perf_counter() - t0
            extra: dict[str, object] = {"success_rate": float(succ.mean()), "oracle_success_rate": float(oracle_success.mean())} if shared.family.reports_success else {}
            if cfg.eval.snapshot:
                extra["snapshot_step"] = cfg.eval.snapshot
            if cfg.eval.weights != "ema":
                extra["weights"] = cfg.eval.weights
            rec = make_record(cfg.env, method_name(cfg), q, seed, rets, oracle, per_task=rets.mean(1).tolist(), planner=asdict(cfg.planner), **extra)
            records.append(rec)
            timings.append({"seed": seed, "warm_start": q, "ms_per_step": ms, "seconds": seconds})
            cache.put(keys[q], rec, timings[-1])
            log(f"[evaluate] seed {seed} {q:>6}: {rec['mean_return']:.3f} +- {rec['std_return']:.3f} (oracle {rec['oracle_return']:.3f}), {ms:.1f} ms/step")
    return records, timings


def evaluate_seed(cfg: Config, run: RunDir, seed: int, tag: str = "", log: Log = print, progress: bool = True) -> list[dict]:
    """Meta-test one seed into the run's evaluation cache and write no results file, so that an
    executor can evaluate the seeds of one run side by side (one job each); `evaluate` then
    gathers them from the cache into results.json. Locked per (seed, tag)."""
    _check_snapshot(cfg)
    return _evaluate_one_seed(cfg, run, seed, tag, _MetaTest(cfg, run), log, progress)[0]


def evaluate(cfg: Config, run: RunDir, tag: str = "", log: Log = print, progress: bool = True) -> list[dict]:
    """Every seed's meta-test (cached ones kept) -> results[-tag].json, report and csv.

    Each seed is locked on its own while it is meta-tested, so processes evaluating other seeds of
    the same run (two `run --seeds s` side by side) go on at once; only the writing of the results
    files is run-wide, and a process that finds it taken waits its turn instead of failing."""
    _check_snapshot(cfg)
    shared = _MetaTest(cfg, run)
    records, timings = [], []
    for seed in cfg.seeds:
        recs, times = _evaluate_one_seed(cfg, run, seed, tag, shared, log, progress)
        records += recs
        timings += times
    with StageLock(run.evaluate_lock(tag), f"the results of {run.root}", wait=True, log=log):
        # wall-clock numbers live apart from the results, so equal seeds give identical results.json
        atomic_write_text(run.timings(tag), json.dumps(timings, indent=2))
        write_report(cfg, run, records, tag)
    return records


def results_table(records: list[dict]) -> str:
    """The Markdown table of a run's evaluation records (one row per method and warm start)."""
    return _rows_table(summarize(records))


def _rows_table(rows: list[dict]) -> str:
    return markdown_table(rows, summary_columns(rows))


def write_report(cfg: Config, run: RunDir, records: list[dict], tag: str = "") -> str:
    rpath, mpath, cpath = run.results(tag)
    write_results(rpath, records)
    rows = summarize(records)
    table = _rows_table(rows)
    atomic_write_text(cpath, csv_table(rows, summary_columns(rows)))
    timing = json.loads(run.timings(tag).read_text()) if run.timings(tag).exists() else []
    ms = float(np.mean([t["ms_per_step"] for t in timing])) if timing else float("nan")
    n_test = len(family_of(cfg).test_tasks())
    atomic_write_text(mpath, report_markdown(cfg.env, cfg.preset, list(cfg.seeds), cfg.eval.episodes_per_task, n_test, table, cfg.planner.solver, ms, rpath.name, tag))
    return table


def run_all(cfg: Config, out: Path, force: bool = False, log: Log = print, progress: bool = True, reuse: Path | None = None) -> list[dict]:
    run = RunDir(out)
    set_threads(cfg.threads)
    save_config(run, cfg, force=force)
    if reuse is not None:
        reuse_from(reuse, run, cfg, log)
    collect(cfg, run, force=force, log=log, progress=progress)
    for seed in cfg.seeds:
        train_seed(cfg, run, seed, force=force, log=log, progress=progress)
    return evaluate(cfg, run, log=log, progress=progress)
