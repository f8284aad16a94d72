"""Route kernels shared by every heuristic: vectorised cheapest insertion.

An agent's path is an open route from its start. Inserting task ``j`` at
position ``q`` of path ``(t_0, ..., t_{k-1})`` puts it before ``t_q``
(``q == k`` appends it). The added distance is

``d(prev_q, j) + d(j, t_q) - d(prev_q, t_q)`` with ``prev_0`` the start and
``d(j, t_k) = d(prev_k, t_k) = 0`` past the end.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from mrta_opt.problem import Problem

__all__ = [
    "insert_at",
    "insertion_cost_table",
    "insertion_costs",
    "insertion_costs_after_insert",
    "path_array",
]


def path_array(paths: Sequence[Sequence[int]], width: int | None = None) -> NDArray[np.intp]:
    """Pad ``paths`` into an ``(n_paths, width)`` int array filled with ``-1``."""
    longest = max((len(p) for p in paths), default=0)
    width = longest if width is None else max(width, longest)
    out = np.full((len(paths), width), -1, dtype=np.intp)
    for i, p in enumerate(paths):
        out[i, : len(p)] = p
    return out


def insertion_costs(
    problem: Problem,
    paths: Sequence[Sequence[int]] | NDArray[np.intp],
    agents: Sequence[int] | NDArray[np.intp] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Cheapest insertion of every task into every given agent's path.

    Parameters
    ----------
    problem : Problem
        Supplies the distances.
    paths : sequence of sequences of int, or int array padded with -1
        ``paths[r]`` is the current path of agent ``agents[r]``.
    agents : sequence of int, optional
        Which agent each path belongs to; defaults to ``0 .. len(paths) - 1``.

    Returns
    -------
    delta : ndarray, shape (n_paths, n_tasks)
        Least added route length for inserting each task. Tasks already on
        the path get ``inf``.
    position : ndarray of int, shape (n_paths, n_tasks)
        Path position achieving ``delta`` (the task goes before the task
        now at that position; the path length means appending).
    """
    arr = np.asarray(paths, dtype=np.intp) if isinstance(paths, np.ndarray) else path_array(paths)
    n_paths, n_t = arr.shape[0], problem.n_tasks
    if n_paths == 0 or n_t == 0:
        shape = (n_paths, n_t)
        return np.full(shape, np.inf), np.zeros(shape, dtype=np.intp)
    arr = arr.reshape(n_paths, -1)
    delta_q = insertion_cost_table(problem, arr, agents)
    position = np.argmin(delta_q, axis=1)
    delta = np.take_along_axis(delta_q, position[:, None, :], axis=1)[:, 0, :]
    on_path = np.zeros((n_paths, n_t), dtype=bool)
    r_idx, c_idx = np.nonzero(arr >= 0)
    on_path[r_idx, arr[r_idx, c_idx]] = True
    delta[on_path] = np.inf
    return delta, position


def insertion_cost_table(
    problem: Problem,
    paths: Sequence[Sequence[int]] | NDArray[np.intp],
    agents: Sequence[int] | NDArray[np.intp] | None = None,
) -> NDArray[np.float64]:
    """Added route length of every task at every insertion position.

    Parameters
    ----------
    problem, paths, agents
        As in :func:`insertion_costs`.

    Returns
    -------
    ndarray, shape (n_paths, width + 1, n_tasks)
        ``table[r, q, j]``: added length of inserting task ``j`` before
        position ``q`` of path ``r`` (``q`` equal to the path length appends);
        positions past a path's end are ``inf``. Tasks already on the path
        are not masked here.
    """
    arr = np.asarray(paths, dtype=np.intp) if isinstance(paths, np.ndarray) else path_array(paths)
    n_paths = arr.shape[0]
    agent_idx = np.arange(n_paths) if agents is None else np.asarray(agents, dtype=np.intp)
    n_t = problem.n_tasks
    if arr.ndim != 2:
        arr = arr.reshape(n_paths, -1)
    width = arr.shape[1]
    if n_paths == 0 or n_t == 0:
        return np.full((n_paths, width + 1, n_t), np.inf)
    dat = problem.agent_task_dist
    dtt = problem.task_task_dist
    lengths = (arr >= 0).sum(axis=1)

    # prev_q for q = 0..width: the start, then the path's tasks.
    # d_prev[r, q, j] = distance from prev_q to task j.
    d_prev = np.empty((n_paths, width + 1, n_t))
    d_prev[:, 0, :] = dat[agent_idx]
    safe = np.where(arr >= 0, arr, 0)
    if width:
        d_prev[:, 1:, :] = dtt[safe]
        # d_next[r, q, j] = d(j, t_q); 0 past the end (open route).
        d_next = np.zeros((n_paths, width + 1, n_t))
        d_next[:, :width, :] = np.where((arr >= 0)[:, :, None], dtt[safe], 0.0)
        # base[r, q] = d(prev_q, t_q); 0 past the end.
        base = np.zeros((n_paths, width + 1))
        base[:, 0] = np.where(lengths > 0, dat[agent_idx, safe[:, 0]], 0.0)
        if width > 1:
            base[:, 1:width] = np.where(arr[:, 1:] >= 0, dtt[safe[:, :-1], safe[:, 1:]], 0.0)
        delta_q = d_prev + d_next - base[:, :, None]
    else:
        delta_q = d_prev
    invalid = np.arange(width + 1)[None, :] > lengths[:, None]
    delta_q[invalid] = np.inf
    return delta_q


def insert_at(path: Sequence[int], task: int, position: int) -> tuple[int, ...]:
    """Return ``path`` with ``task`` inserted before index ``position``."""
    p = tuple(path)
    return (*p[:position], task, *p[position:])


def _path_bases(
    problem: Problem, arr: NDArray[np.intp], agent_idx: NDArray[np.intp]
) -> NDArray[np.float64]:
    """``base[r, q] = d(prev_q, t_q)`` as in :func:`insertion_cost_table` (0 past the end)."""
    n_paths, width = arr.shape
    safe = np.where(arr >= 0, arr, 0)
    base = np.zeros((n_paths, width + 1))
    if width:
        base[:, 0] = np.where(arr[:, 0] >= 0, problem.agent_task_dist[agent_idx, safe[:, 0]], 0.0)
    if width > 1:
        base[:, 1:width] = np.where(
            arr[:, 1:] >= 0, problem.task_task_dist[safe[:, :-1], safe[:, 1:]], 0.0
        )
    return base


def insertion_costs_after_insert(
    problem: Problem,
    delta: NDArray[np.float64],
    position: NDArray[np.intp],
    paths: NDArray[np.intp],
    agents: NDArray[np.intp],
    task: NDArray[np.intp],
    at: NDArray[np.intp],
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Incremental :func:`insertion_costs` after one insertion into each path.

    Only the split edge changes: the old best position is kept (shifted)
    unless it was that edge, the two new edges are compared with it, and
    tasks whose best edge was split are rescanned over the whole path. The
    result equals a full :func:`insertion_costs` recomputation on the new
    paths, bit for bit, with the same lowest-position tie rule (the position
    of tasks on the path is unspecified; their cost is ``inf``).

    Parameters
    ----------
    problem : Problem
        Supplies the distances.
    delta, position : ndarray, shape (n_paths, n_tasks)
        :func:`insertion_costs` of the paths *before* the insertion.
    paths : ndarray of int, shape (n_paths, width)
        The paths *after* the insertion, padded with ``-1``.
    agents : ndarray of int, shape (n_paths,)
        Owner of each path.
    task, at : ndarray of int, shape (n_paths,)
        ``task[r]`` was inserted at index ``at[r]`` of path ``r``.

    Returns
    -------
    delta, position : ndarray, shape (n_paths, n_tasks)
        New arrays (the inputs are not modified).
    """
    dat, dtt = problem.agent_task_dist, problem.task_task_dist
    n_paths, width = paths.shape
    rows = np.arange(n_paths)
    lengths = (paths >= 0).sum(axis=1)
    first = at == 0
    prev = np.where(first, 0, paths[rows, np.maximum(at - 1, 0)])
    has_next = at + 1 < lengths
    nxt = np.where(has_next, paths[rows, np.minimum(at + 1, width - 1)], 0)

    d_prev = dtt[prev]
    if first.any():
        d_prev[first] = dat[agents[first]]
    d_new = dtt[task]
    base1 = np.where(first, dat[agents, task], dtt[prev, task])
    e1 = d_prev + d_new - base1[:, None]
    d_next = np.where(has_next[:, None], dtt[nxt], 0.0)
    base2 = np.where(has_next, dtt[task, nxt], 0.0)
    e2 = d_new + d_next - base2[:, None]

    at_col = at[:, None]
    split = position == at_col
    best_v = np.where(split, np.inf, delta)
    best_p = position + (position > at_col)
    take = (e1 < best_v) | ((e1 == best_v) & (at_col < best_p))
    best_v = np.where(take, e1, best_v)
    best_p = np.where(take, at_col, best_p)
    take = (e2 < best_v) | ((e2 == best_v) & (at_col + 1 < best_p))
    best_v = np.where(take, e2, best_v)
    best_p = np.where(take, at_col + 1, best_p)

    on_path = np.zeros(best_v.shape, dtype=bool)
    r_idx, c_idx = np.nonzero(paths >= 0)
    on_path[r_idx, paths[r_idx, c_idx]] = True
    rr, jj = np.nonzero(split & ~on_path)
    if rr.size:
        # Full column scan for tasks whose best edge was the one split.
        sub = paths[rr]
        safe = np.where(sub >= 0, sub, 0)
        col = jj[:, None]
        cand_prev = np.empty((rr.size, width + 1))
        cand_prev[:, 0] = dat[agents[rr], jj]
        cand_prev[:, 1:] = dtt[safe, col]
        cand_next = np.zeros((rr.size, width + 1))
        cand_next[:, :width] = np.where(sub >= 0, dtt[safe, col], 0.0)
        cand = cand_prev + cand_next - _path_bases(problem, paths, agents)[rr]
        cand[np.arange(width + 1)[None, :] > lengths[rr, None]] = np.inf
        q = np.argmin(cand, axis=1)
        best_v[rr, jj] = cand[np.arange(rr.size), q]
        best_p[rr, jj] = q
    best_v[on_path] = np.inf
    return best_v, best_p
