"""Decode solver values into routes, and find what an integer point violates."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mrta_opt.errors import InvalidSolutionError
from mrta_opt.formulation.model import MilpModel

__all__ = ["Decoded", "arc_values", "decode"]

INTEGRALITY_TOL = 1e-4


@dataclass(frozen=True)
class Decoded:
    """An integer point read as routes.

    Attributes
    ----------
    routes : tuple of tuple of int
        One route per agent, following ``x`` then ``y`` arcs.
    cycles : tuple of tuple of int
        Closed cycles of tasks not reached from any agent (subtours).
    long_routes : tuple of int
        Agents whose route exceeds the capacity ``L_t``.
    """

    routes: tuple[tuple[int, ...], ...]
    cycles: tuple[tuple[int, ...], ...]
    long_routes: tuple[int, ...]

    @property
    def feasible(self) -> bool:
        """No subtour and no over-long route: the routes are a valid allocation."""
        return not self.cycles and not self.long_routes


def arc_values(
    model: MilpModel, values: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Dense ``X`` (agents x tasks) and ``Y`` (tasks x tasks) from a column vector."""
    values = np.asarray(values, dtype=np.float64)
    X = np.zeros(model.x_col.shape)
    has_x = model.x_col >= 0
    X[has_x] = values[model.x_col[has_x]]
    n_t = model.problem.n_tasks
    Y = np.zeros((n_t, n_t))
    has = model.y_col >= 0
    Y[has] = values[model.y_col[has]]
    return X, Y


def decode(model: MilpModel, values: NDArray[np.float64], tol: float = INTEGRALITY_TOL) -> Decoded:
    """Read an integer solution of ``model`` as routes, cycles and capacity breaches.

    Binary columns are rounded at 0.5 after checking that they are within
    ``tol`` of 0 or 1; the degree structure is then checked (every task has
    exactly one predecessor, at most one successor; every agent at most one
    first task), so a bad solver answer raises instead of becoming routes.

    Raises
    ------
    InvalidSolutionError
        If the values are not integral or break the degree rows.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.shape != (model.n_cols,):
        raise InvalidSolutionError(
            f"solver returned {values.shape} values for a model with {model.n_cols} columns"
        )
    ints = values[model.integer]
    off = np.abs(ints - np.round(ints))
    if off.size and off.max() > tol:
        k = int(np.argmax(off))
        raise InvalidSolutionError(
            f"solver solution is not integral: a binary column is {ints[k]!r} (tolerance {tol})"
        )
    X, Y = arc_values(model, values)
    Xb, Yb = X > 0.5, Y > 0.5
    n_a, n_t = Xb.shape
    indeg = Xb.sum(axis=0) + Yb.sum(axis=0)
    if n_t and (indeg != 1).any():
        bad = np.flatnonzero(indeg != 1)[:5].tolist()
        raise InvalidSolutionError(
            f"solver solution breaks the degree rows: tasks {bad} have in-degree != 1"
        )
    if (Yb.sum(axis=1) > 1).any() or (Xb.sum(axis=1) > 1).any():
        raise InvalidSolutionError("solver solution gives a task or agent two successors")
    succ = np.where(Yb.any(axis=1), np.argmax(Yb, axis=1), -1)
    seen = np.zeros(n_t, dtype=bool)
    routes: list[tuple[int, ...]] = []
    for a in range(n_a):
        route: list[int] = []
        if Xb[a].any():
            node = int(np.argmax(Xb[a]))
            while node >= 0 and not seen[node]:
                seen[node] = True
                route.append(node)
                node = int(succ[node])
        routes.append(tuple(route))
    cycles: list[tuple[int, ...]] = []
    for start in np.flatnonzero(~seen):
        if seen[start]:
            continue
        cycle: list[int] = []
        node = int(start)
        while not seen[node]:
            seen[node] = True
            cycle.append(node)
            node = int(succ[node])
            if node < 0:  # cannot happen with in-degree 1 everywhere
                raise InvalidSolutionError("solver solution has a path not reached by any agent")
        cycles.append(tuple(cycle))
    lim = model.problem.route_limits
    long_routes = tuple(a for a, r in enumerate(routes) if len(r) > lim[a])
    return Decoded(routes=tuple(routes), cycles=tuple(cycles), long_routes=long_routes)
