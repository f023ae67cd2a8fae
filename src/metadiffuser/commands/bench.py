"""`metadiffuser bench`: planning latency and return per solver setting, the planner's overhead
over its bare network calls, and training throughput, for one trained run.

Every setting reuses the run's trained models; only the planner's solver, number of steps and
warm start change. Returns are measured on the test tasks with one warm-start quality, as a
fraction of the Oracle's return on the same tasks.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import torch

from metadiffuser.checkpoint import atomic_write_text
from metadiffuser.config import PlannerConfig
from metadiffuser.data.prepare import plan_arrays
from metadiffuser.data.storage import load_datasets
from metadiffuser.diffusion.solvers import timesteps
from metadiffuser.diffusion.train import train_diffusion
from metadiffuser.evaluation.agent import meta_test
from metadiffuser.evaluation.report import fraction_of_oracle
from metadiffuser.evaluation.rollout import oracle_policy, run_episodes
from metadiffuser.loading import train_data
from metadiffuser.methods.components import context_of
from metadiffuser.methods.planner_agent import PlannerAgent
from metadiffuser.methods.registry import load_agent
from metadiffuser.planning.planner import Planner, solver_options
from metadiffuser.resume import TrainRuntime
from metadiffuser.runs import RunDir, family_of, load_config
from metadiffuser.runtime import Log, resolve_device, seed_everything, set_threads


def parse_setting(text: str) -> dict:
    """'ddim:10', 'dpm++2m:5', 'ddpm', 'ddim:10:warm0.3', 'ddpm:noguide' or 'ddim:5:c2' (2 candidate
    plans) -> planner overrides."""
    parts = text.split(":")
    out: dict = {"solver": parts[0], "sample_steps": None, "replan_from": 0.0}
    for p in parts[1:]:
        if p.startswith("warm"):
            out["replan_from"] = float(p[4:])
        elif p == "noguide":
            out["guide_scale"] = 0.0
        elif p.startswith("c") and p[1:].isdigit():
            out["n_candidates"] = int(p[1:])
        elif p != "all":
            out["sample_steps"] = int(p)
    solver_options(PlannerConfig(**out))  # an unknown solver fails here, before any work
    return out


def network_ms(planner: Planner, n_envs: int, repeats: int = 5) -> float:
    """Milliseconds of the bare noise-model calls one planning step needs, on the same batch."""
    x, k, z = planner.network_batch(n_envs)
    calls = planner.network_calls_per_plan()
    with torch.no_grad():
        planner.model(x, k, z)
        t0 = time.perf_counter()
        for _ in range(repeats * calls):
            planner.model(x, k, z)
    return 1000 * (time.perf_counter() - t0) / repeats


def guide_ms(planner: Planner, n_envs: int, repeats: int = 5) -> float:
    """Milliseconds of the guide's networks (R and P, forward + one backward) one planning step
    needs: one gradient per guided denoising step, plus the final scoring of the candidates."""

    if planner.guide is None:
        return 0.0
    B = n_envs * planner.cfg.n_candidates
    H, D = planner.model.horizon, planner.obs_dim + planner.act_dim
    x, z = torch.randn(B, H, D, device=planner.device), torch.randn(B, planner.context.z_dim, device=planner.device)
    ks = timesteps(planner.diffusion, planner.opts, planner.warm_level())
    guided = sum(1 for k in ks if k >= planner.opts.t_stopgrad) if planner.opts.guide_scale else 0
    kt = torch.zeros(B, dtype=torch.long)
    planner.guide.gradient(x, z, kt)
    t0 = time.perf_counter()
    for _ in range(repeats):
        for _ in range(guided):
            planner.guide.gradient(x, z, kt)
        with torch.no_grad():
            planner.scorer.objective(x, z)
    return 1000 * (time.perf_counter() - t0) / repeats


def training_steps_per_second(cfg, run: RunDir, seed: int, steps: int = 30) -> float:
    """Diffusion training throughput with the run's config (fresh weights, the run's data)."""

    device = resolve_device(cfg.device)
    context, norms = context_of(cfg, run, seed, device)
    family, tasks, by_q = train_data(cfg, run)

    plans = plan_arrays(by_q["expert"], norms, cfg.diffusion.horizon, family.obs_dim)
    z_bank = torch.randn(len(tasks), 4, cfg.context.z_dim)
    d = dataclasses.replace(cfg.diffusion, steps=steps)
    t0 = time.perf_counter()
    train_diffusion(d, plans, z_bank, family.obs_dim, family.act_dim, TrainRuntime(torch.Generator().manual_seed(0), device, progress=False))
    return steps / (time.perf_counter() - t0)


def run_bench(run_dir: Path, settings: list[str], seed: int = 0, warm_start: str = "expert", episodes: int | None = None, log: Log = print) -> list[dict]:
    run = RunDir(run_dir)
    cfg = load_config(run)
    if episodes is not None:
        cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, episodes_per_task=episodes))
    family = family_of(cfg)
    test = family.test_tasks()
    E = cfg.eval.episodes_per_task
    device = resolve_device(cfg.device)
    agent = load_agent(cfg, run, seed, device)
    if not isinstance(agent, PlannerAgent):
        raise ValueError(f"bench times planners; {run_dir} holds a {cfg.agent} agent")
    base = agent.planner
    warm = load_datasets(run.data, family, test, warm_start)
    oracle = float(run_episodes(family, test, oracle_policy(family, test, E), E, seed=0).mean())
    rows = []
    for text in settings:
        over = parse_setting(text)
        planner = base.with_config(dataclasses.replace(cfg.planner, **over))
        gen = seed_everything(10_000 + seed)
        rets, ms = meta_test(family, agent.with_planner(planner), warm, E, seed, gen)
        net = network_ms(planner, len(test) * E)
        gms = guide_ms(planner, len(test) * E)
        row = {
            "setting": text,
            **over,
            "network_calls": planner.network_calls_per_plan(),
            "mean_return": float(rets.mean()),
            "std_return": float(rets.std()),
            "oracle_return": oracle,
            "fraction_of_oracle": fraction_of_oracle(float(rets.mean()), oracle),
            "ms_per_step": ms,
            "network_ms_per_step": net,
            "guide_ms_per_step": gms,
            "overhead": ms / net - 1,  # everything beyond the noise model
            "overhead_beyond_networks": ms / (net + gms) - 1,  # beyond the noise model and the guide's R, P
        }
        rows.append(row)
        log(
            f"[bench] {text:>14}: return {row['mean_return']:.3f} ({row['fraction_of_oracle']:.3f} of oracle), {ms:.1f} ms/step, "
            f"overhead {100 * row['overhead']:.0f}% ({100 * row['overhead_beyond_networks']:.0f}% beyond all networks)"
        )
    return rows


def bench_table(rows: list[dict], base: str | None = None) -> str:
    """Markdown: each setting's return and latency, and its speed-up and return relative to `base`."""
    lines = [
        "| setting | network calls | return | fraction of oracle | ms / env step | U-Net ms | guide ms "
        "| overhead vs U-Net | overhead vs all networks | speed-up | return vs base |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    if not rows:
        return "\n".join(lines)
    ref = next((r for r in rows if r["setting"] == base), rows[0])
    for r in rows:
        lines.append(
            f"| {r['setting']} | {r['network_calls']} | {r['mean_return']:.3f} +- {r['std_return']:.3f} | {r['fraction_of_oracle']:.3f} "
            f"| {r['ms_per_step']:.1f} | {r['network_ms_per_step']:.1f} | {r.get('guide_ms_per_step', 0.0):.1f} | {100 * r['overhead']:.0f}% "
            f"| {100 * r.get('overhead_beyond_networks', r['overhead']):.0f}% "
            f"| {ref['ms_per_step'] / r['ms_per_step']:.1f}x | {r['fraction_of_oracle'] / ref['fraction_of_oracle']:.3f} |"
        )
    return "\n".join(lines)


def write_bench(run_dir: Path, rows: list[dict], extra: dict, tag: str = "") -> Path:
    suffix = f"-{tag}" if tag else ""
    path = Path(run_dir) / f"bench{suffix}.md"
    atomic_write_text(Path(run_dir) / f"bench{suffix}.json", json.dumps({"rows": rows, **extra}, indent=2))
    text = f"# Planner benchmark: {run_dir}\n\n{bench_table(rows, extra.get('base'))}\n\n"
    text += f"torch threads {torch.get_num_threads()}; {extra.get('train_steps_per_s', float('nan')):.1f} diffusion training steps/s.\n"
    text += f"Warm-start data: {extra.get('warm_start')}; seed {extra.get('seed')}; {extra.get('episodes')} episodes per test task.\n"
    atomic_write_text(path, text)
    return path


def main(argv: list[str]) -> int:
    """`metadiffuser bench ARGS`."""
    p = argparse.ArgumentParser(prog="metadiffuser bench", description="planning latency and return per solver setting of a trained run")
    p.add_argument("--out", type=Path, required=True, help="the run directory")
    p.add_argument(
        "--settings",
        nargs="+",
        default=["ddpm", "ddim:10", "ddim:5", "dpm++2m:10", "dpm++2m:5", "ddim:10:warm0.3"],
        help="solver[:steps][:warmF][:noguide][:cN] (F: re-plan from F*K, the previous plan re-noised; noguide: guide scale 0; N candidate plans)",
    )
    p.add_argument("--base", default=None, help="the setting speed-ups are relative to (default: the first)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warm-start", default="expert", help="warm-start data quality of the contexts")
    p.add_argument("--episodes", type=int, default=None, help="episodes per test task (default: the run's)")
    p.add_argument("--train-steps", type=int, default=30, help="diffusion training steps timed for throughput (0: skip)")
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--tag", default="")
    args = p.parse_args(argv)
    set_threads(args.threads)
    rows = run_bench(args.out, args.settings, args.seed, args.warm_start, args.episodes)
    cfg = load_config(RunDir(args.out))
    tps = training_steps_per_second(cfg, RunDir(args.out), args.seed, args.train_steps) if args.train_steps > 0 else float("nan")
    extra = {"base": args.base or args.settings[0], "train_steps_per_s": tps, "warm_start": args.warm_start, "seed": args.seed,
             "episodes": args.episodes or cfg.eval.episodes_per_task}
    path = write_bench(args.out, rows, extra, args.tag)
    print(bench_table(rows, extra["base"]))
    print(f"\n{tps:.1f} diffusion training steps/s; written to {path}")
    return 0
