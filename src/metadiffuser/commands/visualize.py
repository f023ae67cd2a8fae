"""`metadiffuser visualize RUN_DIR`: the run's figures (and optionally a rollout video) in
RUN_DIR/figures, linked from report.md."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from metadiffuser.checkpoint import atomic_write_text
from metadiffuser.data.storage import load_datasets
from metadiffuser.methods.planner_agent import PlannerAgent
from metadiffuser.methods.registry import load_agent, method_name
from metadiffuser.runs import RunDir, family_of, load_config
from metadiffuser.runtime import Log, resolve_device, seed_everything
from metadiffuser.visualization import figures
from metadiffuser.visualization.recording import record_episodes

FIGURE_SECTION = "## Figures"


def _planner_and_z(run_dir: Path, seed: int, warm_start: str = "expert"):
    run = RunDir(run_dir)
    cfg = load_config(run)
    family = family_of(cfg)
    agent = load_agent(cfg, run, seed, resolve_device(cfg.device))
    if not isinstance(agent, PlannerAgent):
        raise ValueError(f"visualize draws a planner's plans; {run_dir} holds a {cfg.agent} agent")
    gen = seed_everything(20_000 + seed)
    warm = load_datasets(run.data, family, family.test_tasks(), warm_start)
    z = agent.contexts(warm, gen)
    return run, cfg, family, agent.planner, z, gen


def visualize(
    run_dir: Path, seed: int = 0, baseline: Path | None = None, video: bool = False, max_tasks: int = 10, max_steps: int | None = None, log: Log = print
) -> dict:
    """All figures of a run (episodes cut at `max_steps` if given)."""
    run, cfg, family, planner, z, gen = _planner_and_z(run_dir, seed)
    out = run.root / "figures"
    tasks = family.test_tasks()[:max_tasks]
    z = z[: len(tasks)]
    made: dict[str, Path] = {}
    numbers: dict[str, float] = {}
    name = method_name(cfg)
    episodes = {name: record_episodes(family, tasks, planner, z, seed=123, generator=gen, max_steps=max_steps)}
    if family.name.startswith("point-robot"):
        if baseline is not None:
            _, bcfg, _, bplanner, bz, bgen = _planner_and_z(baseline, seed)
            episodes[f"{method_name(bcfg)} (baseline)"] = record_episodes(family, tasks, bplanner, bz[: len(tasks)], seed=123, generator=bgen, max_steps=max_steps)
        made["paths"] = figures.save(figures.point_robot_paths(episodes), out / "paths.png")
    # generated vs real, with and without the dynamics guide
    lam = cfg.planner.lam if cfg.planner.lam != 0 else 1.0
    pair = {}
    for label, p in ((f"lambda={lam:g}", figures.with_lambda(planner, lam)), ("lambda=0", figures.with_lambda(planner, 0.0))):
        ep = record_episodes(family, tasks[:1], p, z[:1], seed=321, generator=torch.Generator().manual_seed(seed), max_steps=max_steps)[0]
        pair[label] = ep
        numbers[f"model_zeta {label}"] = figures.model_discrepancy(planner, ep, z[:1])
    T = len(next(iter(pair.values())).plans)
    steps = sorted({0, T // 4, T // 2, (3 * T) // 4})
    fig, gaps = figures.plan_vs_real(family, pair, steps)
    numbers.update({f"open_loop_gap {k}": v for k, v in gaps.items()})
    made["plan_vs_real"] = figures.save(fig, out / "plan_vs_real.png")
    warm = {q: load_datasets(run.data, family, family.test_tasks(), q) for q in cfg.eval.warm_starts}
    made["contexts"] = figures.save(figures.context_pca(family, planner, warm, cfg.eval.context_windows, 16, gen), out / "contexts.png")
    try:
        made["learning_curves"] = figures.save(figures.learning_curves(run.root / "tb"), out / "learning_curves.png")
    except FileNotFoundError as e:
        log(f"[visualize] no learning curves: {e}")
    summary = _write_summary(run, made, numbers, seed)
    for k, v in made.items():
        log(f"[visualize] {k}: {v}")
    for k, x in numbers.items():
        log(f"[visualize] {k}: {x:.4g}")
    if video:  # last, so that the figures are written even where no GL backend can render
        from metadiffuser.visualization.video import render_episode

        made["video"] = render_episode(family, tasks[0], planner, z[:1], out / "episode", generator=gen, max_steps=max_steps)
        summary = _write_summary(run, made, numbers, seed)
        log(f"[visualize] video: {made['video']}")
    return summary


def _write_summary(run: RunDir, made: dict, numbers: dict, seed: int) -> dict:
    summary = {"files": {k: str(Path(v).relative_to(run.root)) for k, v in made.items()}, "numbers": numbers, "seed": seed}
    atomic_write_text(run.root / "figures" / "figures.json", json.dumps(summary, indent=2))
    _link_in_report(run, summary)
    return summary


def _link_in_report(run: RunDir, summary: dict) -> None:
    """Replace the figures section of report.md (written by evaluate) with links to the images."""
    path = run.results()[1]
    text = path.read_text() if path.exists() else f"# {run.root.name}\n"
    text = text.split(FIGURE_SECTION)[0].rstrip() + "\n\n" + FIGURE_SECTION + "\n\n"
    for key, rel in summary["files"].items():
        text += f"![{key}]({rel})\n\n" if rel.endswith(".png") or rel.endswith(".gif") else f"[{key}]({rel})\n\n"
    nums = summary["numbers"]
    if nums:
        text += "| quantity | value |\n|---|---|\n" + "".join(f"| {k} | {v:.4g} |\n" for k, v in nums.items())
    atomic_write_text(path, text)


def main(argv: list[str]) -> int:
    """`metadiffuser visualize ARGS`."""
    p = argparse.ArgumentParser(prog="metadiffuser visualize", description="figures (and a video) of a trained run")
    p.add_argument("--out", type=Path, required=True, help="the run directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--baseline", type=Path, default=None, help="another run (e.g. UDiffuser) drawn beside it on Point-Robot")
    p.add_argument("--video", action="store_true", help="MuJoCo families: render one planned test episode (MP4 or GIF)")
    p.add_argument("--max-tasks", type=int, default=10)
    p.add_argument("--max-steps", type=int, default=None, help="cut the drawn episodes (and the video) after this many steps")
    args = p.parse_args(argv)
    visualize(args.out, args.seed, args.baseline, args.video, args.max_tasks, args.max_steps)
    return 0
