"""Sequential greedy insertion: the ``greedy`` method, the MILP's first incumbent and
the oracle CBBA reproduces under DMG.

Each step commits the (agent, task) pair of highest score among agents with
room left and tasks not yet assigned, inserting the task where it adds the
least distance to that agent's path. The default score is minus the
cheapest insertion cost; ``sequential_greedy`` takes any score so the
consensus engine's classic bidders can be checked against it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from mrta_opt.errors import InvalidOptionError
from mrta_opt.problem import Problem, require_problem
from mrta_opt.routing import insert_at, unchecked_insertion_costs

__all__ = ["ScoreFunction", "sequential_greedy"]

# score(problem, agent, path, delta) -> score per task (higher is better),
# where delta[j] is the cheapest insertion cost of task j into path.
ScoreFunction = Callable[[Problem, int, tuple[int, ...], NDArray[np.float64]], NDArray[np.float64]]


def _negative_insertion_cost(
    problem: Problem, agent: int, path: tuple[int, ...], delta: NDArray[np.float64]
) -> NDArray[np.float64]:
    return -delta


def sequential_greedy(
    problem: Problem, score: ScoreFunction | None = None
) -> tuple[tuple[int, ...], ...]:
    """Sequential greedy allocation under ``score``.

    Parameters
    ----------
    problem : Problem
        The instance.
    score : callable, optional
        ``score(problem, agent, path, delta) -> ndarray (n_tasks,)``; higher
        wins. Defaults to ``-delta`` (cheapest insertion). Ties go to the
        lower agent index, then the lower task index.

    Returns
    -------
    tuple of tuple of int
        One route per agent, every task assigned.

    Raises
    ------
    InvalidOptionError
        For a ``score`` that is not callable, or that returns anything but
        ``n_tasks`` real numbers (NaN included) for an agent.
    """
    require_problem("sequential_greedy", problem)
    if score is not None and not callable(score):
        raise InvalidOptionError(f"sequential_greedy: score must be callable, got {score!r}")
    score = _negative_insertion_cost if score is None else _checked(score)
    n_a, n_t, lim = problem.n_agents, problem.n_tasks, problem.route_limits
    paths: list[tuple[int, ...]] = [() for _ in range(n_a)]
    delta, position = unchecked_insertion_costs(problem, paths)
    scores = np.vstack([score(problem, a, (), delta[a]) for a in range(n_a)])
    taken = np.zeros(n_t, dtype=bool)
    for _ in range(n_t):
        masked = np.where(taken[None, :], -np.inf, scores)
        full = np.fromiter((len(p) >= lim[a] for a, p in enumerate(paths)), bool, n_a)
        masked[full] = -np.inf
        flat = int(np.argmax(masked))  # row-major: lowest agent, then lowest task
        agent, task = divmod(flat, n_t)
        if not np.isfinite(masked[agent, task]):
            raise RuntimeError("sequential greedy found no feasible insertion")
        paths[agent] = insert_at(paths[agent], task, int(position[agent, task]))
        taken[task] = True
        row_delta, row_pos = unchecked_insertion_costs(problem, [paths[agent]], [agent])
        delta[agent], position[agent] = row_delta[0], row_pos[0]
        scores[agent] = score(problem, agent, paths[agent], delta[agent])
    return tuple(paths)


def _checked(score: ScoreFunction) -> ScoreFunction:
    """``score``, refusing any answer that is not ``n_tasks`` real numbers (``+-inf`` allowed)."""

    def checked(
        problem: Problem, agent: int, path: tuple[int, ...], delta: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        out = score(problem, agent, path, delta)
        arr = np.asarray(out)
        if arr.shape != (problem.n_tasks,) or arr.dtype.kind not in "fiu":
            raise InvalidOptionError(
                f"sequential_greedy: score returned {arr.dtype} values of shape {arr.shape} "
                f"for agent {agent}; expected {problem.n_tasks} real numbers, one per task"
            )
        if arr.dtype.kind == "f" and np.isnan(arr).any():
            task = int(np.flatnonzero(np.isnan(arr))[0])
            raise InvalidOptionError(
                f"sequential_greedy: score returned NaN for agent {agent}, task {task}"
            )
        return out

    return checked
