"""`metadiffuser` command line: one subcommand per pipeline stage, and `run` for all of them.

    metadiffuser run [--env point-robot] [--preset cpu] [--out DIR] [--force] [--reuse RUN] [CONFIG FLAGS]
    metadiffuser collect|pretrain|train|evaluate --out DIR [CONFIG FLAGS]
    metadiffuser report RUN_DIR [RUN_DIR ...] [--tag TAG]
    metadiffuser report --summary docs/results   (the headline table, from the published tables)
    metadiffuser experiment NAME --env E [--preset P] [--seeds 0 1 2] [--out DIR] [--executor local|ray] [CONFIG FLAGS]
        NAME: main warm-start generative dual-guide context-drop diffusion-steps guidance-weight history train-data
    metadiffuser bench --out DIR [--settings ddpm ddim:10 dpm++2m:5 ddim:10:warm0.3 ...] [--tag T]
    metadiffuser visualize --out DIR [--baseline RUN] [--video]   (figures in DIR/figures, linked from report.md)
    metadiffuser expert train --env cheetah-vel [--out DIR] [--steps N ...]   (MuJoCo families)
    metadiffuser expert export --out DIR     (copy the chosen expert + medium to the shipped weights)

CONFIG FLAGS override any field of the preset, e.g. `--planner.lam 0.5 --diffusion.beta 1`
(`metadiffuser run --help` lists them all). A stage started in an existing run directory
reads its `config.json`; flags given then are applied on top of it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import tyro

from metadiffuser import pipeline
from metadiffuser.commands.bench import main as bench_main
from metadiffuser.commands.visualize import main as visualize_main
from metadiffuser.config import PRESETS, Config, identity_diff
from metadiffuser.evaluation.report import markdown_table, read_results, summarize, summary_columns
from metadiffuser.experiments.definitions import EXPERIMENTS, get_experiment, select_arms
from metadiffuser.experiments.jobs import RayExecutor
from metadiffuser.experiments.runner import publish_tables, run_experiment
from metadiffuser.experiments.summary import write_summary
from metadiffuser.experts.command import main as expert_main
from metadiffuser.methods.registry import agent_of
from metadiffuser.presets import make_config
from metadiffuser.resume import StageBusy
from metadiffuser.runs import RunDir, check_data, load_config, save_config
from metadiffuser.runtime import set_threads


def _wants_help(argv: list[str]) -> bool:
    return "-h" in argv or "--help" in argv


STAGES = ("run", "collect", "pretrain", "train", "evaluate")


def _base_config(run: RunDir | None, env: str | None, preset: str | None, config: Path | None) -> Config:
    if config is not None:
        return load_config(RunDir(config.parent if config.suffix == ".json" else config))
    if run is not None and run.config.exists() and env is None and preset is None:
        return load_config(run)
    return make_config(env or "point-robot", preset or "cpu")


def _parse_config(base: Config, argv: list[str], prog: str) -> Config:
    return tyro.cli(Config, default=base, args=argv, prog=prog, config=(tyro.conf.FlagConversionOff,))


def _default_out(cfg: Config) -> Path:
    return Path("runs") / f"{cfg.env}-{cfg.preset}-{time.strftime('%Y%m%d-%H%M%S')}"


def stage_main(stage: str, argv: list[str]) -> int:
    pre = argparse.ArgumentParser(prog=f"metadiffuser {stage}", add_help=False)
    pre.add_argument("--env", default=None)
    pre.add_argument("--preset", default=None, choices=PRESETS)
    pre.add_argument("--out", type=Path, default=None)
    pre.add_argument("--force", action="store_true", help="redo stages whose outputs already exist")
    pre.add_argument("--tag", default="", help="evaluate: write results-<tag>.json instead of results.json")
    pre.add_argument("--quiet", action="store_true", help="no progress bars")
    pre.add_argument("--config", type=Path, default=None, help="start from this config.json (or run directory) instead of a preset")
    pre.add_argument("--reuse", type=Path, default=None, help="run: copy datasets and context models from this run where the config matches")
    known, rest = pre.parse_known_args(argv)
    if _wants_help(rest):  # before any check: help needs no run directory
        print(pre.format_help())
        _parse_config(_base_config(None, known.env, known.preset, known.config), ["--help"], f"metadiffuser {stage}")
    if known.out is None and stage != "run":
        print(f"metadiffuser {stage}: --out DIR (the run directory) is required", file=sys.stderr)
        return 2
    run = RunDir(known.out) if known.out else None
    base = _base_config(run, known.env, known.preset, known.config)
    cfg = _parse_config(base, rest, f"metadiffuser {stage}")
    run = run or RunDir(_default_out(cfg))
    progress = not known.quiet
    if stage == "run":
        records = pipeline.run_all(cfg, run.root, force=known.force, progress=progress, reuse=known.reuse)
        print(pipeline.results_table(records))
        print(f"\nrun directory: {run.root}")
        return 0

    set_threads(cfg.threads)
    if stage == "collect":
        save_config(run, cfg, force=known.force)
        pipeline.collect(cfg, run, force=known.force, progress=progress)
    elif stage in ("pretrain", "train"):
        check_data(run)
        save_config(run, cfg, force=known.force)
        fn = agent_of(cfg).stage(stage)
        if fn is None:
            print(f"metadiffuser {stage}: the {cfg.agent} agent has no {stage} stage; `train` trains it")
            return 0
        for seed in cfg.seeds:
            fn(cfg, run, seed, force=known.force, progress=progress)
    elif stage == "evaluate":
        if not known.tag and run.config.exists() and identity_diff(load_config(run), cfg):
            print("metadiffuser evaluate: these settings differ from the run's config.json; give --tag NAME so results.json is kept", file=sys.stderr)
            return 2
        records = pipeline.evaluate(cfg, run, tag=known.tag, progress=progress)
        print(pipeline.results_table(records))
    return 0


def report_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="metadiffuser report", description="Summarise results.json files of one or more runs, or (--summary) the published tables")
    p.add_argument("runs", nargs="*", type=Path)
    p.add_argument("--tag", default="")
    p.add_argument("--by", default="env,method,warm_start", help="comma-separated record keys to group by")
    p.add_argument(
        "--summary", type=Path, default=None, metavar="DIR",
        help="the headline table from the published tables in DIR (e.g. docs/results): printed, and written to DIR/summary.md|.csv|.png",
    )
    args = p.parse_args(argv)
    if args.summary is not None:

        print(write_summary(args.summary))
        return 0
    if not args.runs:
        p.error("give one or more run directories (or --summary DIR)")
    records = []
    for r in args.runs:
        path = r if r.suffix == ".json" else RunDir(r).results(args.tag)[0]
        for rec in read_results(path):
            rec.setdefault("run", str(r))
            records.append(rec)
    keys = tuple(args.by.split(","))
    rows = summarize(records, keys)
    print(markdown_table(rows, list(keys) + [c for c in summary_columns(rows) if c not in keys]))
    return 0


def experiment_parser(prog: str, experiments: dict) -> argparse.ArgumentParser:
    """The flags of `metadiffuser experiment` itself (the config flags come after them)."""
    pre = argparse.ArgumentParser(
        prog=prog,
        add_help=False,
        usage=f"{prog} --env E [--preset P] [--seeds 0 1 2] [--arm-seeds 0] [--arms COLUMN ...] [--out DIR] [--publish DIR] [--carry DIR] [--executor local|ray] [CONFIG FLAGS]",
        description=f"Run one of the paper's tables (NAME: {' '.join(experiments)}) and write NAME.md / .csv / .png beside the paper's numbers.",
        epilog="CONFIG FLAGS: any field of the preset's config (--seeds, --threads, --planner.solver ddim, ...); "
        "`metadiffuser experiment NAME --env E --help` lists them all.",
    )
    pre.add_argument("--env", default="point-robot", help="the task family (default point-robot)")
    pre.add_argument("--preset", default="cpu", choices=PRESETS)
    pre.add_argument("--out", type=Path, default=None, help="experiment folder (default runs/experiments/<env>-<preset>)")
    pre.add_argument("--quiet", action="store_true", help="no progress bars")
    pre.add_argument(
        "--arm-seeds", type=int, nargs="+", default=None, help="seeds of the arms that train models of their own (baselines, ablations); default: --seeds; a subset of them"
    )
    pre.add_argument(
        "--arms", nargs="+", default=None, help="run only these columns (a column, or its first word: Prompt-DT takes its three warm starts); the Oracle is always kept"
    )
    pre.add_argument(
        "--publish", type=Path, default=None, help="also copy the tables to DIR/<experiment>-<env>.md|.csv (e.g. docs/results) and their per-seed records to DIR/records/"
    )
    pre.add_argument(
        "--carry",
        type=Path,
        default=None,
        help="add the seeds and columns that DIR/records/<experiment>-<env>.json holds and this run lacks, where their config hash is this run's (e.g. docs/results)",
    )
    pre.add_argument("--executor", default="local", choices=("local", "ray"), help="where the jobs run: here, in order, or as Ray tasks")
    pre.add_argument("--address", default=None, help="--executor ray: the cluster to join (default: start a local one)")
    pre.add_argument("--ray.num-cpus", dest="ray_num_cpus", type=float, default=1.0, help="--executor ray: CPUs each task declares")
    pre.add_argument("--ray.num-gpus", dest="ray_num_gpus", type=float, default=0.0, help="--executor ray: GPUs each task declares")
    return pre


def experiment_main(argv: list[str]) -> int:
    if _wants_help(argv) and (not argv or argv[0].startswith("-")):
        print(experiment_parser("metadiffuser experiment NAME", EXPERIMENTS).format_help())
        return 0
    if not argv or argv[0].startswith("-"):
        print(f"metadiffuser experiment: name one of {', '.join(EXPERIMENTS)}", file=sys.stderr)
        return 2
    exp = get_experiment(argv[0])
    pre = experiment_parser(f"metadiffuser experiment {exp.name}", EXPERIMENTS)
    known, rest = pre.parse_known_args(argv[1:])
    if known.arms is not None:
        exp = select_arms(exp, tuple(known.arms))
    if _wants_help(rest):
        print(pre.format_help())
    cfg = _parse_config(make_config(known.env, known.preset), rest, f"metadiffuser experiment {exp.name}")
    set_threads(cfg.threads)
    out = known.out or Path("runs") / "experiments" / f"{cfg.env}-{cfg.preset}"
    executor = RayExecutor(known.address, known.ray_num_cpus, known.ray_num_gpus) if known.executor == "ray" else None
    arm_seeds = None if known.arm_seeds is None else tuple(known.arm_seeds)
    run_experiment(exp, cfg, out, progress=not known.quiet, executor=executor, arm_seeds=arm_seeds, carry=known.carry)
    print((out / f"{exp.name}.md").read_text())
    if known.publish is not None:
        for path in publish_tables(exp, cfg.env, out, known.publish):
            print(f"[experiment] published {path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    cmd, rest = argv[0], argv[1:]
    try:
        if cmd in STAGES:
            return stage_main(cmd, rest)
        if cmd == "report":
            return report_main(rest)
        if cmd == "expert":
            return expert_main(rest)
        if cmd == "bench":
            return bench_main(rest)
        if cmd == "experiment":
            return experiment_main(rest)
        if cmd == "visualize":
            return visualize_main(rest)
    except (ValueError, FileNotFoundError, StageBusy) as e:  # DatasetError, CheckpointError are ValueErrors
        print(f"metadiffuser {cmd}: error: {e}", file=sys.stderr)
        return 2
    except SystemExit as e:  # argparse / tyro after --help (0) or a usage error (2)
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    except KeyboardInterrupt:
        print(f"metadiffuser {cmd}: interrupted; finished stages and saved checkpoints are kept", file=sys.stderr)
        return 130
    print(f"metadiffuser: unknown command {cmd!r}; choose from {', '.join(STAGES + ('report', 'experiment', 'bench', 'visualize', 'expert'))}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
