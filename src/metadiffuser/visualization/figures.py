"""The figures of `metadiffuser visualize` (matplotlib, headless Agg backend).

Each function returns a Figure; `save` writes it as PNG. They read a trained run and make their
own short rollouts, so they show the run as it is, not numbers copied from elsewhere.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from metadiffuser.context.pretrain import encode_task_windows  # noqa: E402
from metadiffuser.data.prepare import normalize_plans, normalize_transitions  # noqa: E402
from metadiffuser.data.windows import context_windows  # noqa: E402
from metadiffuser.diffusion.guidance import DynamicsGuide  # noqa: E402
from metadiffuser.planning.planner import Planner  # noqa: E402
from metadiffuser.visualization.recording import RecordedEpisode, replay_open_loop  # noqa: E402


def save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    return path


def _grid(n: int, size: float = 2.6):
    cols = min(5, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(size * cols, size * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.remove()
    return fig, list(axes.flat[:n])


def point_robot_paths(episodes: dict[str, list[RecordedEpisode]], plan_every: int = 4):
    """One panel per test task: the goal, each method's executed path and (faint) the plans
    it made every `plan_every` steps."""
    first = next(iter(episodes.values()))
    fig, axes = _grid(len(first))
    colours = dict(zip(episodes, ["tab:blue", "tab:orange", "tab:green", "tab:red"]))
    for i, ax in enumerate(axes):
        goal = first[i].task.params[:2]
        theta = np.linspace(0, np.pi, 100)
        ax.plot(np.cos(theta), np.sin(theta), color="0.85", lw=1)
        for name, eps in episodes.items():
            ep, c = eps[i], colours[name]
            for t in range(0, len(ep.plans), plan_every):
                ax.plot(ep.plans[t, :, 0], ep.plans[t, :, 1], color=c, alpha=0.25, lw=1)
            ax.plot(ep.states[:, 0], ep.states[:, 1], color=c, lw=2, label=f"{name} ({ep.ret:.2f})")
        ax.scatter([goal[0]], [goal[1]], marker="*", s=120, color="k", zorder=5)
        ax.scatter([0], [0], marker="o", s=15, color="k")
        ax.set_title(f"task {first[i].task.index}", fontsize=9)
        ax.set_xlim(-1.2, 1.2)
        ax.set_ylim(-0.3, 1.2)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc="lower left")
    fig.suptitle("Point-Robot: executed paths (solid) and plans (faint); goal = star; return in legend", fontsize=10)
    return fig


def plan_vs_real(family, episodes: dict[str, RecordedEpisode], steps: list[int], dims: int = 3):
    """For a few steps of one episode per setting (e.g. lambda = 0 vs the preset's): the
    planned states beside those the env reached executing the plan's actions open-loop.
    Returns the figure and, per setting, the mean squared state discrepancy over the steps."""
    names = list(episodes)
    d = min(dims, family.obs_dim)
    fig, axes = plt.subplots(len(names), len(steps), figsize=(3.2 * len(steps), 2.6 * len(names)), squeeze=False)
    gaps = {}
    for r, name in enumerate(names):
        ep = episodes[name]
        errs = []
        for c, t in enumerate(steps):
            ax = axes[r][c]
            t = min(t, len(ep.plans) - 1)
            plan = ep.plans[t]
            real = replay_open_loop(family, ep.task, ep.env_states[t], plan[:, family.obs_dim :])
            errs.append(float(np.mean((plan[:, : family.obs_dim] - real) ** 2)))
            for k in range(d):
                line = ax.plot(plan[:, k], "--", lw=1.2)[0]
                ax.plot(real[:, k], "-", lw=1.2, color=line.get_color())
            ax.set_title(f"{name}, step {t}: gap {errs[-1]:.3g}", fontsize=8)
            ax.tick_params(labelsize=7)
        gaps[name] = float(np.mean(errs))
        axes[r][0].set_ylabel(f"{name}\nmean gap {gaps[name]:.3g}", fontsize=8)
    fig.suptitle(f"planned (dashed) vs reached open-loop (solid), first {d} state dims; gap = mean squared error", fontsize=9)
    return fig, gaps


def plan_discrepancy(planner: Planner, xn: torch.Tensor, z: torch.Tensor) -> np.ndarray:
    """zeta (the dynamics model's discrepancy) of each normalised trajectory xn [B, H, D] under
    its context z [B, z_dim]: numpy [B]."""
    with torch.no_grad():
        return DynamicsGuide(planner.context.dynamics, planner.obs_dim).objective(xn, z.to(xn.device)).cpu().numpy()


def model_discrepancy(planner: Planner, episode: RecordedEpisode, z: torch.Tensor) -> float:
    """Mean zeta (the dynamics model's discrepancy, normalised units) of an episode's plans."""
    xn = torch.from_numpy(normalize_plans(np.asarray(episode.plans, dtype=np.float32), planner.norms, planner.obs_dim))
    return float(plan_discrepancy(planner, xn, z.expand(len(xn), -1)).mean())


def context_pca(family, planner: Planner, warm: dict[str, list], n_windows: int, n_sets: int, generator: torch.Generator):
    """A 2-D PCA of the test tasks' contexts (n_sets per task, each from random windows of its
    warm-start data), one panel per warm-start quality, coloured by the task's parameter."""
    zs, colour, panel = [], [], []
    for q, datasets in warm.items():
        for ds in datasets:
            w = normalize_transitions(context_windows(ds.episodes, planner.context.h), planner.norms, family.obs_dim, family.act_dim)
            z = encode_task_windows(planner.context, torch.from_numpy(w), n_windows, generator, n_sets=n_sets).cpu().numpy()
            zs.append(z)
            colour += [family.param_summary(ds.task.params)] * len(z)
            panel += [q] * len(z)
    Z = np.concatenate(zs)
    Zc = Z - Z.mean(0)
    _, _, vt = np.linalg.svd(Zc, full_matrices=False)
    P = Zc @ vt[:2].T
    qs = list(warm)
    fig, axes = plt.subplots(1, len(qs), figsize=(3.4 * len(qs), 3.0), squeeze=False)
    colours, panels = np.asarray(colour), np.asarray(panel)
    for ax, q in zip(axes[0], qs):
        m = panels == q
        sc = ax.scatter(P[m, 0], P[m, 1], c=colours[m], cmap="viridis", s=10, vmin=colours.min(), vmax=colours.max())
        ax.set_title(f"{q} warm-start data", fontsize=9)
        ax.tick_params(labelsize=7)
    fig.colorbar(sc, ax=list(axes[0]), shrink=0.8, label="task parameter")
    fig.suptitle("contexts z of the test tasks (PCA of all panels together)", fontsize=9, y=1.03)
    return fig


def learning_curves(tb_root: Path):
    """Losses from the run's TensorBoard logs: the context model's and the diffusion model's."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    series: dict[str, tuple[list, list]] = {}
    for events in sorted(Path(tb_root).rglob("events.out.tfevents*")):
        acc = EventAccumulator(str(events.parent), size_guidance={"scalars": 0})
        acc.Reload()
        seed = events.parent.parent.name
        for tag in acc.Tags()["scalars"]:
            pts = acc.Scalars(tag)
            series[f"{seed} {tag}"] = ([p.step for p in pts], [p.value for p in pts])
    if not series:
        raise FileNotFoundError(f"no TensorBoard logs under {tb_root}")
    tags = sorted({k.split(" ", 1)[1] for k in series})
    fig, axes = _grid(len(tags), size=3.0)
    for ax, tag in zip(axes, tags):
        for key, (x, y) in series.items():
            if key.endswith(" " + tag):
                ax.plot(x, y, lw=1, label=key.split(" ")[0])
        ax.set_title(tag, fontsize=9)
        ax.set_yscale("log" if min(min(v[1]) for k, v in series.items() if k.endswith(" " + tag)) > 0 else "linear")
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6)
    return fig


def with_lambda(planner: Planner, lam: float) -> Planner:
    return planner.with_config(dataclasses.replace(planner.cfg, lam=lam))
