"""Slicing episodes into the two kinds of windows the method trains on.

* plan windows, length H: rows [s_t, a_t] that the diffusion model generates;
* context windows, length h: rows (s_t, a_t, r_t, s_{t+1}) that the encoder reads.

Plan windows never cross an episode boundary. A truncated episode gives its length-H slices (none
if it is shorter than H); an episode that ended by *termination* (Hopper or Walker falling, an
Ant flipping) is continued past its end by its terminal state, held with zero actions, as an
absorbing state, and gives a window from every step: otherwise the data of a weak expert (every
episode of a task falling before H steps) has no plan windows at all, and the planner never
sees how a trajectory ends. Context
windows do not either, except that episodes shorter than h (a random policy's Hopper falls
within ~20 steps) are joined end to end so they still give windows: every row stays a real
transition of the task, which is all the context encoder needs.
"""

from __future__ import annotations

import numpy as np

from metadiffuser.data.episodes import Episode


def _starts(T: int, length: int) -> range:
    return range(0, T - length + 1)


def gather_windows(rows: np.ndarray, starts: np.ndarray, length: int) -> np.ndarray:
    """[len(starts), length, D]: the windows rows[t : t + length] for each start t."""
    return rows[np.asarray(starts)[:, None] + np.arange(length)]


def plan_window_index(episodes: list[Episode], horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows [N, obs_dim + act_dim], starts [M]): the [s_t, a_t] rows of every episode end to end (a
    terminated one continued by H - 1 absorbing rows) and where each plan window starts in them, so
    windows can be cut when sampled instead of held H times over (`plan_windows` cuts them all)."""
    if horizon < 1:
        raise ValueError(f"planning horizon must be >= 1, got {horizon}")
    rows_out: list[np.ndarray] = []
    starts_out: list[np.ndarray] = []
    offset = 0
    for ep in episodes:
        rows = np.concatenate([ep.observations[:-1], ep.actions], axis=1)
        if ep.terminations[-1]:
            absorbing = np.concatenate([ep.observations[-1], np.zeros(ep.actions.shape[1], rows.dtype)])
            rows = np.concatenate([rows, np.repeat(absorbing[None], horizon - 1, axis=0)])
            starts = range(len(ep))
        else:
            starts = _starts(len(ep), horizon)
        rows_out.append(rows)
        starts_out.append(offset + np.asarray(starts, dtype=np.int64))
        offset += len(rows)
    starts_all = np.concatenate(starts_out) if starts_out else np.zeros(0, np.int64)
    if len(starts_all) == 0:
        raise ValueError(f"no episode is at least {horizon} steps long: cannot cut plan windows of H={horizon}")
    return np.concatenate(rows_out).astype(np.float32), starts_all


def plan_windows(episodes: list[Episode], horizon: int) -> np.ndarray:
    """[M, H, obs_dim + act_dim]: every length-H slice of [s_t, a_t] inside an episode, and for a
    terminated episode also the slices that run past its end into the absorbing terminal state."""
    rows, starts = plan_window_index(episodes, horizon)
    return gather_windows(rows, starts, horizon)


def transitions(ep: Episode) -> np.ndarray:
    """[T, 2*obs_dim + act_dim + 1]: rows (s, a, r, s')."""
    return np.concatenate([ep.observations[:-1], ep.actions, ep.rewards[:, None], ep.observations[1:]], axis=1).astype(np.float32)


def absorbing_transitions(ep: Episode, n: int) -> np.ndarray:
    """[n or 0, 2*obs_dim + act_dim + 1]: for an episode that ended by termination, n rows
    (s_T, a = 0, r = 0, s_T): the absorbing rows that plan windows continue it with. Training R
    and P on them too makes a plan that falls score as fallen (no further reward, e.g. no alive
    bonus) instead of as whatever R extrapolates for those rows."""
    if n <= 0 or not ep.terminations[-1]:
        return np.zeros((0, 2 * ep.observations.shape[1] + ep.actions.shape[1] + 1), np.float32)
    s_T = ep.observations[-1]
    row = np.concatenate([s_T, np.zeros(ep.actions.shape[1]), [0.0], s_T]).astype(np.float32)
    return np.repeat(row[None], n, axis=0)


def context_window_index(episodes: list[Episode], h: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows [N, 2*obs_dim + act_dim + 1], starts [M]): the transitions the context windows are cut
    from (episodes shorter than h joined end to end) and where each length-h window starts in them."""
    if h < 1:
        raise ValueError(f"context length h must be >= 1, got {h}")
    rows_out: list[np.ndarray] = []
    starts_out: list[np.ndarray] = []
    short: list[np.ndarray] = []
    offset = 0
    for ep in episodes:
        tr = transitions(ep)
        if len(ep) < h:
            short.append(tr)
            if sum(len(x) for x in short) < h:
                continue
            tr, short = np.concatenate(short), []
        rows_out.append(tr)
        starts_out.append(offset + np.asarray(_starts(len(tr), h), dtype=np.int64))
        offset += len(tr)
    if not rows_out:
        raise ValueError(f"no episode is at least {h} steps long: cannot cut context windows of h={h}")
    return np.concatenate(rows_out), np.concatenate(starts_out)


def context_windows(episodes: list[Episode], h: int) -> np.ndarray:
    """[M, h, 2*obs_dim + act_dim + 1]: every length-h slice of transitions inside an episode."""
    rows, starts = context_window_index(episodes, h)
    return gather_windows(rows, starts, h)


def sample_window_sets(windows: np.ndarray, n_sets: int, n_windows: int, rng: np.random.Generator) -> np.ndarray:
    """[n_sets, n_windows, h, D]: random groups of windows (with replacement) to aggregate into z."""
    idx = rng.integers(0, len(windows), size=(n_sets, n_windows))
    return windows[idx]
