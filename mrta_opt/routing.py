"""Route kernels shared by every heuristic: vectorised cheapest insertion.

An agent's path is an open route from its start. Inserting task ``j`` at
position ``q`` of path ``(t_0, ..., t_{k-1})`` puts it before ``t_q``
(``q == k`` appends it). The added distance is

``d(prev_q, j) + d(j, t_q) - d(prev_q, t_q)`` with ``prev_0`` the start and
``d(j, t_k) = d(prev_k, t_k) = 0`` past the end.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrta_opt.errors import InvalidOptionError
from mrta_opt.problem import Problem, is_index, require_problem
from mrta_opt.registry import check_int

__all__ = [
    "MAX_PATH_WIDTH",
    "insert_at",
    "insertion_advance",
    "insertion_cost_table",
    "insertion_costs",
    "insertion_positions",
    "insertion_values",
    "path_array",
    "path_edges",
    "unchecked_insertion_costs",
]


#: widest padded path :func:`path_array` makes: a path holds each task at most once, and a
#: world of a million tasks would need terabytes for its task-to-task distances alone
MAX_PATH_WIDTH = 10**6


_PLAIN = (list, tuple)  # sequences checked without the slower abstract-class test


def path_array(paths: Sequence[Sequence[int]], width: int | None = None) -> NDArray[np.intp]:
    """Pad ``paths`` into an ``(n_paths, width)`` int array filled with ``-1``.

    Raises
    ------
    InvalidOptionError
        For ``paths`` that are not sequences of task indices (ints >= 0, not
        bools), or a ``width`` that is not an int in ``0 ..``
        :data:`MAX_PATH_WIDTH`.
    """
    return _padded(paths, width, "path_array")


def _padded(paths: Any, width: Any, where: str) -> NDArray[np.intp]:
    """:func:`path_array`, its errors naming ``where``."""
    if width is not None:
        width = check_int(where, "width", width, minimum=0, maximum=MAX_PATH_WIDTH)
    if type(paths) not in _PLAIN and (
        isinstance(paths, (str, bytes)) or not isinstance(paths, Sequence)
    ):  # fmt: skip
        raise InvalidOptionError(f"{where}: paths must be a sequence of paths, got {paths!r}")
    for i, p in enumerate(paths):
        if type(p) not in _PLAIN and (
            isinstance(p, (str, bytes)) or not isinstance(p, (Sequence, np.ndarray))
        ):  # fmt: skip
            raise InvalidOptionError(f"{where}: paths[{i}] must be a sequence of tasks, got {p!r}")
        # the common case first, fast: a list or tuple of Python ints >= 0
        if not (all(type(t) is int for t in p) and (not p or min(p) >= 0)):
            for t in p:
                if not (is_index(t) and t >= 0):
                    raise InvalidOptionError(
                        f"{where}: paths[{i}] holds {t!r}; a task index is an int >= 0"
                    )
    return _pad(paths, width)


def _pad(paths: Sequence[Sequence[int]], width: int | None = None) -> NDArray[np.intp]:
    """:func:`path_array` of paths already known to be task indices."""
    longest = max((len(p) for p in paths), default=0)
    width = longest if width is None else max(width, longest)
    out = np.full((len(paths), width), -1, dtype=np.intp)
    for i, p in enumerate(paths):
        out[i, : len(p)] = p
    return out


def _checked_paths(
    where: str, problem: Problem, paths: Any, agents: Any
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """``paths`` as a padded 2-D int array and ``agents`` as indices, both checked.

    The checks are reductions over the paths, far cheaper than the tables built from them.
    """
    require_problem(where, problem)
    if isinstance(paths, np.ndarray):
        if paths.dtype.kind not in "iu" or paths.ndim not in (1, 2):
            raise InvalidOptionError(
                f"{where}: paths must be an int array of shape (n_paths, width) padded with -1, "
                f"got {paths.dtype} values of shape {paths.shape}"
            )
        arr = np.asarray(paths, dtype=np.intp)
        arr = arr.reshape(-1, 1) if arr.ndim == 1 else arr
        given = True
    else:
        arr = _padded(paths, None, where)  # tasks >= 0, padded at the end
        given = False
    n_paths, n_t = arr.shape[0], problem.n_tasks
    if arr.size and (given or arr.max() >= n_t):
        bad = (arr < -1) | (arr >= n_t)
        bad[:, 1:] |= (arr[:, 1:] >= 0) & (arr[:, :-1] < 0)  # a task after padding
        if bad.any():
            r, q = np.argwhere(bad)[0].tolist()
            raise InvalidOptionError(
                f"{where}: paths[{r}, {q}] is {int(arr[r, q])}; expected a task 0..{n_t - 1}, "
                "with -1 only as padding after the path's tasks"
            )
    if agents is None:
        return arr, np.arange(n_paths)
    idx = np.asarray(agents)
    n_a = problem.n_agents
    if idx.dtype.kind not in "iu" or idx.shape != (n_paths,) or (
        n_paths and not (idx.min() >= 0 and idx.max() < n_a)
    ):  # fmt: skip
        raise InvalidOptionError(
            f"{where}: agents must be {n_paths} agent indices in 0..{n_a - 1}, one per path, "
            f"got {agents!r}"
        )
    return arr, idx.astype(np.intp, copy=False)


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

    Raises
    ------
    InvalidOptionError
        For paths that are not task indices of ``problem`` (ints, not bools,
        ``0 .. n_tasks - 1``, ``-1`` only as trailing padding of an array), or
        ``agents`` that are not one agent index of ``problem`` per path.
    """
    arr, agent_idx = _checked_paths("insertion_costs", problem, paths, agents)
    return _cheapest(problem, arr, agent_idx)


def unchecked_insertion_costs(
    problem: Problem,
    paths: Sequence[Sequence[int]] | NDArray[np.intp],
    agents: Sequence[int] | NDArray[np.intp] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """:func:`insertion_costs` without its argument checks, for loops over valid paths.

    The heuristics call it on paths they built or checked themselves, once
    per step, where the checks would cost a noticeable share of the step.
    Bad paths or agents give wrong numbers or numpy errors here: use
    :func:`insertion_costs` for anything given from outside.
    """
    arr = np.asarray(paths, dtype=np.intp) if isinstance(paths, np.ndarray) else _pad(paths)
    arr = arr.reshape(-1, 1) if arr.ndim == 1 else arr
    agent_idx = np.arange(arr.shape[0]) if agents is None else np.asarray(agents, dtype=np.intp)
    return _cheapest(problem, arr, agent_idx)


def _cheapest(
    problem: Problem, arr: NDArray[np.intp], agent_idx: NDArray[np.intp]
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """:func:`insertion_costs` of a 2-D padded ``arr`` and ``agent_idx``."""
    n_paths, n_t = arr.shape[0], problem.n_tasks
    if n_paths == 0 or n_t == 0:
        shape = (n_paths, n_t)
        return np.full(shape, np.inf), np.zeros(shape, dtype=np.intp)
    delta_q = _cost_table(problem, arr, agent_idx)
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

    Raises
    ------
    InvalidOptionError
        As :func:`insertion_costs`.
    """
    arr, agent_idx = _checked_paths("insertion_cost_table", problem, paths, agents)
    return _cost_table(problem, arr, agent_idx)


def _cost_table(
    problem: Problem, arr: NDArray[np.intp], agent_idx: NDArray[np.intp]
) -> NDArray[np.float64]:
    """:func:`insertion_cost_table` of checked 2-D ``arr`` and ``agent_idx`` (the kernels' own)."""
    n_paths, width = arr.shape
    n_t = problem.n_tasks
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
    """Return ``path`` with ``task`` inserted before index ``position``.

    Raises
    ------
    InvalidOptionError
        For a ``task`` that is not an int >= 0, or a ``position`` that is
        not an int in ``0 .. len(path)``.
    """
    p = tuple(path)
    check_int("insert_at", "task", task, minimum=0)
    check_int("insert_at", "position", position, minimum=0, maximum=len(p))
    return (*p[:position], task, *p[position:])


# Per path: ``inner`` (least cost over the interior positions, before an
# existing task), ``append`` (cost of appending) and ``edges`` (the length of
# the leg into each path position, ``-inf`` past the end), with ``inf`` in
# ``inner`` and ``append`` for tasks on the path. The cheapest insertion is
# ``minimum(inner, append)``; positions are not kept but found, for the tasks
# actually inserted, by one scan of their path (:func:`insertion_positions`).
# Every number is computed with the same operations, in the same order, as
# :func:`insertion_cost_table`, so all results equal it bit for bit.

_WORK = threading.local()  # per-thread scratch arrays (see _work)


def path_edges(
    problem: Problem, paths: NDArray[np.intp], agents: NDArray[np.intp], width: int | None = None
) -> NDArray[np.float64]:
    """``edges[r, q]``: length of the leg into position ``q`` of path ``r`` (``-inf`` past the end).

    The leg into position 0 starts at the agent; ``width`` pads the result (default the paths').
    """
    n_paths, w = paths.shape
    out = np.full((n_paths, w if width is None else width), -np.inf)
    if w == 0:
        return out
    safe = np.where(paths >= 0, paths, 0)
    legs = np.empty((n_paths, w))
    legs[:, 0] = problem.agent_task_dist[agents, safe[:, 0]]
    legs[:, 1:] = problem.task_task_dist[safe[:, :-1], safe[:, 1:]]
    on = paths >= 0
    out[:, :w][on] = legs[on]
    return out


def insertion_values(
    problem: Problem, paths: NDArray[np.intp], agents: NDArray[np.intp]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``inner, append`` of the value-only kernel for padded ``paths`` (``inf`` on the path)."""
    arr = paths.reshape(paths.shape[0], -1)
    n_paths, n_t = arr.shape[0], problem.n_tasks
    table = _cost_table(problem, arr, agents)
    lengths = (arr >= 0).sum(axis=1)
    rows = np.arange(n_paths)
    append = table[rows, lengths]
    table[rows, lengths] = np.inf
    inner = table.min(axis=1, initial=np.inf)
    r_idx, c_idx = np.nonzero(arr >= 0)
    on_path = np.zeros((n_paths, n_t), dtype=bool)
    on_path[r_idx, arr[r_idx, c_idx]] = True
    inner[on_path] = np.inf
    append[on_path] = np.inf
    return inner, append


def _leg_costs(
    problem: Problem,
    paths: NDArray[np.intp],
    edges: NDArray[np.float64],
    agents: NDArray[np.intp],
    tasks: NDArray[np.intp],
) -> NDArray[np.float64]:
    """Cost of ``tasks[r]`` at each position ``q < width`` of path ``r`` (``inf`` past the end).

    The result is a per-thread scratch array, valid until the next call.
    """
    n_t = problem.n_tasks
    k, w = paths.shape
    idx, d_next, cand = _leg_work(k, w)
    np.multiply(paths, n_t, out=idx)
    idx += tasks[:, None]
    # d(t_q, j); padding (-1) wraps to some distance, made inf by the -inf legs below.
    problem.task_task_dist.reshape(-1).take(idx, out=d_next, mode="wrap")
    cand[:, 0] = problem.agent_task_dist[agents, tasks]
    cand[:, 1:] = d_next[:, :-1]
    cand += d_next
    cand -= edges
    return cand


def _leg_work(k: int, w: int) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64]]:
    buf = getattr(_WORK, "legs", None)
    if buf is None or buf[0].size < k * w:
        size = max(k * w, 0 if buf is None else buf[0].size)
        buf = (np.empty(size, dtype=np.intp), np.empty(size), np.empty(size))
        _WORK.legs = buf
    return tuple(b[: k * w].reshape(k, w) for b in buf)  # type: ignore[return-value]


def insertion_positions(
    problem: Problem,
    paths: NDArray[np.intp],
    edges: NDArray[np.float64],
    lengths: NDArray[np.intp],
    agents: NDArray[np.intp],
    tasks: NDArray[np.intp],
    inner: NDArray[np.float64],
    append: NDArray[np.float64],
) -> NDArray[np.intp]:
    """Cheapest insertion position of ``tasks[r]`` into path ``r``, as :func:`insertion_costs`.

    ``inner``/``append`` are the kernel values of those tasks (shape ``(n,)``); the
    lowest position wins ties and appending only wins when strictly cheaper.
    """
    inside = append >= inner
    if inside.all():
        w = int(lengths.max())
        cand = _leg_costs(problem, paths[:, :w], edges[:, :w], agents, tasks)
        return cand.argmin(axis=1)
    pos = lengths.copy()
    idx = inside.nonzero()[0]
    if idx.size:
        w = int(lengths[idx].max())
        cand = _leg_costs(problem, paths[idx, :w], edges[idx, :w], agents[idx], tasks[idx])
        pos[idx] = cand.argmin(axis=1)
    return pos


def insertion_advance(
    problem: Problem,
    inner: NDArray[np.float64],
    append: NDArray[np.float64],
    paths: NDArray[np.intp],
    edges: NDArray[np.float64],
    lengths: NDArray[np.intp],
    agents: NDArray[np.intp],
    task: NDArray[np.intp],
    at: NDArray[np.intp],
    free: NDArray[np.float64],
) -> None:
    """Insert ``task[r]`` at index ``at[r]`` of path ``r`` and update the kernel, in place.

    ``paths``, ``edges`` and ``lengths`` are updated too. ``free`` is 0 for tasks
    off the path and ``inf`` on it (``task`` already marked). Appending adds one
    interior edge and changes the append costs. An insertion inside the path
    replaces one edge by two: a task keeps ``min(old best, new edges)`` unless
    the replaced edge attained its old best and both new edges are worse (or
    tie), then its interior edges are rescanned.
    """
    dat, dtt = problem.agent_task_dist, problem.task_task_dist
    n, n_t = task.size, inner.shape[1]
    rows, d_prev, d_new, new_v, d_nxt, redo = _work(n, n_t)
    prev = paths[rows, at - 1]  # at == 0 reads the padding: replaced by the start below
    dtt.take(prev, axis=0, out=d_prev, mode="clip")
    base1 = dtt[prev, task]
    if not at.all():
        first = (at == 0).nonzero()[0]
        d_prev[first] = dat[agents[first]]
        base1[first] = dat[agents[first], task[first]]
    dtt.take(task, axis=0, out=d_new, mode="clip")
    d_new += free  # inf on the path: new edges never count for tasks on it
    is_app = at >= lengths
    appended = is_app.nonzero()[0]
    n_app = appended.size
    inner[rows, task] = np.inf
    np.add(d_prev, d_new, out=new_v)
    new_v -= base1[:, None]  # edge prev -> new task, at position `at`
    if n_app < n:
        # Rows that append have no next task: their e0 and e2 are overwritten.
        nxt = paths[rows, at]
        base2 = dtt[task, nxt]
        dtt.take(nxt, axis=0, out=d_nxt, mode="clip")
        e0 = d_prev
        e0 += d_nxt
        e0 -= edges[rows, at][:, None]  # the replaced edge prev -> next
        e2 = d_nxt
        e2 += d_new
        e2 -= base2[:, None]  # new task -> next, position at + 1
        if n_app:
            e2[appended] = np.inf
        np.minimum(new_v, e2, out=new_v)
        np.minimum(e0, new_v, out=e0)
        if n_app:
            e0[appended] = -np.inf  # equals no kernel value: no rescans there
        np.equal(e0, inner, out=redo)
    # -- the path and its legs, shifted right of the insertion (in place) -----------
    width = int(lengths.max()) + 1
    shift = _after(paths.shape[1])[at, : width - 1]  # shift[r, q]: q + 1 > at[r]
    p_w, e_w = paths[:, :width], edges[:, :width]
    p_w[:, 1:][shift] = p_w[:, :-1][shift]
    e_w[:, 1:][shift] = e_w[:, :-1][shift]
    p_w[rows, at] = task
    e_w[rows, at] = base1
    if n_app < n:
        m = rows if not n_app else (~is_app).nonzero()[0]
        e_w[m, at[m] + 1] = base2[m]
        append[m, task[m]] = np.inf
    lengths += 1
    # -- the values --------------------------------------------------------------------
    np.minimum(inner, new_v, out=inner)
    if n_app < n and redo.any():
        rr, jj = np.divmod(redo.reshape(-1).nonzero()[0], n_t)
        w = int(lengths[rr].max())
        cand = _leg_costs(problem, p_w[rr, :w], e_w[rr, :w], agents[rr], jj)
        inner[rr, jj] = cand.min(axis=1)
    if n_app:
        append[appended] = d_new[appended]  # d(new end, j) (+ 0 - 0 in the kernel, exactly)


def _work(n: int, n_t: int) -> tuple[NDArray[Any], ...]:
    """Per-thread scratch for :func:`insertion_advance`: ``arange(n)``, four float
    arrays and one bool array of shape ``(n, n_t)``.

    Reusing them avoids fresh large temporaries every step, whose page faults
    cost more than the arithmetic (the allocator returns them to the system).
    """
    last = getattr(_WORK, "last", None)
    if last is not None and last[0] == n and last[1] == n_t:
        return last[2]
    buf = getattr(_WORK, "buf", None)
    if buf is None or buf[0].shape[0] < n or buf[0].shape[1] != n_t:
        rows = max(n, 0 if buf is None or buf[0].shape[1] != n_t else buf[0].shape[0])
        buf = (*(np.empty((rows, n_t)) for _ in range(4)), np.empty((rows, n_t), bool))
        _WORK.buf = buf
    out = (np.arange(n), *(b[:n] for b in buf))
    _WORK.last = (n, n_t, out)
    return out


def _after(width: int) -> NDArray[np.bool_]:
    """Cached ``(width + 1, width)`` table: ``[a, q]`` is ``q + 1 > a``."""
    tab = getattr(_WORK, "after", None)
    if tab is None or tab.shape[1] != width:
        tab = np.arange(1, width + 1)[None, :] > np.arange(width + 1)[:, None]
        _WORK.after = tab
    return tab
