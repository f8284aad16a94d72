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

__all__ = ["insert_at", "insertion_costs", "path_array"]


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
    n_paths = arr.shape[0]
    agent_idx = np.arange(n_paths) if agents is None else np.asarray(agents, dtype=np.intp)
    n_t = problem.n_tasks
    if n_paths == 0 or n_t == 0:
        shape = (n_paths, n_t)
        return np.full(shape, np.inf), np.zeros(shape, dtype=np.intp)
    if arr.ndim != 2:
        arr = arr.reshape(n_paths, -1)
    width = arr.shape[1]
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
    position = np.argmin(delta_q, axis=1)
    delta = np.take_along_axis(delta_q, position[:, None, :], axis=1)[:, 0, :]
    on_path = np.zeros((n_paths, n_t), dtype=bool)
    r_idx, c_idx = np.nonzero(arr >= 0)
    on_path[r_idx, arr[r_idx, c_idx]] = True
    delta[on_path] = np.inf
    return delta, position


def insert_at(path: Sequence[int], task: int, position: int) -> tuple[int, ...]:
    """Return ``path`` with ``task`` inserted before index ``position``."""
    p = tuple(path)
    return (*p[:position], task, *p[position:])
