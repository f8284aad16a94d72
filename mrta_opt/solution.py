"""Solutions: routes per agent, recomputed cost, status and solver metadata."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence, Set
from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING, Any

import numpy as np

from mrta_opt.errors import InvalidOptionError, InvalidSolutionError
from mrta_opt.plotting import agent_color
from mrta_opt.problem import Problem, is_index, require_problem

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = [
    "BOUND_TOL",
    "GAP_TOL",
    "OPTIMALITY_TOL",
    "Solution",
    "Status",
    "agent_color",
    "bound_gap_error",
    "normalize_routes",
]

Routes = tuple[tuple[int, ...], ...]

#: relative slack by which a stored lower bound may exceed its solution's cost
#: (solver round-off); more means the bound or the cost is wrong
BOUND_TOL = 1e-6

#: relative gap at or below which a solution counts as proven optimal; a stored
#: status ``optimal`` whose bound leaves a larger gap contradicts itself (the exact
#: methods report ``optimal`` only within it)
OPTIMALITY_TOL = 1e-6

#: how far (absolute, plus :data:`OPTIMALITY_TOL` relative) a stored gap may differ
#: from ``(cost - bound) / cost``: the round-off of computing it again
GAP_TOL = 1e-9

#: the fields :meth:`Solution.from_routes` computes itself, never taken from its caller
_COMPUTED_FIELDS = ("cost", "gap")


class Status(str, Enum):
    """Outcome of a solve; compares equal to its string value."""

    OPTIMAL = "optimal"
    FEASIBLE = "feasible"
    TIME_LIMIT = "time_limit"
    NOT_CONVERGED = "not_converged"
    INFEASIBLE = "infeasible"
    ERROR = "error"

    def __str__(self) -> str:
        return self.value


def normalize_routes(routes: Sequence[Sequence[Any]]) -> Routes:
    """Turn any nested sequence of task indices into a tuple of int tuples.

    Raises
    ------
    InvalidSolutionError
        If an entry is not an integer.
    """
    if isinstance(routes, (str, bytes)) or not isinstance(routes, Iterable):
        raise InvalidSolutionError(f"routes must be a sequence of routes, got {routes!r}")
    if isinstance(routes, (Set, Mapping)):  # no order: which route is whose is arbitrary
        raise InvalidSolutionError(
            f"routes must be an ordered sequence of routes, one per agent "
            f"(got {type(routes).__name__})"
        )
    out = []
    for a, route in enumerate(routes):
        if isinstance(route, (str, bytes)) or not isinstance(route, Iterable):
            raise InvalidSolutionError(f"route {a} must be a sequence of task indices, "
                                       f"got {route!r}")
        if isinstance(route, (Set, Mapping)):  # no order: the route's cost would be arbitrary
            raise InvalidSolutionError(
                f"route {a} must be an ordered sequence (got {type(route).__name__})"
            )
        clean = []
        for t in route:
            if not is_index(t):
                if isinstance(t, (float, np.floating)) and float(t).is_integer():
                    t = int(t)
                else:
                    raise InvalidSolutionError(
                        f"route of agent {a} holds a non-integer task index {t!r}"
                    )
            clean.append(int(t))
        out.append(tuple(clean))
    return tuple(out)


def check_routes(problem: Problem, routes: Routes) -> None:
    """Raise :class:`InvalidSolutionError` unless ``routes`` fit ``problem``."""
    if len(routes) != problem.n_agents:
        raise InvalidSolutionError(
            f"solution has {len(routes)} routes but the problem has {problem.n_agents} agents"
        )
    seen: dict[int, int] = {}
    for a, route in enumerate(routes):
        # a task that does not exist first: a route naming task 999 is wrong about
        # the task, whatever its length
        for t in route:
            if not 0 <= t < problem.n_tasks:
                raise InvalidSolutionError(
                    f"agent {a} visits task {t}, out of range for {problem.n_tasks} tasks"
                )
        if len(route) > problem.route_limits[a]:
            limit = problem.capacity if problem.capacities is None else problem.capacities[a]
            raise InvalidSolutionError(f"agent {a} does {len(route)} tasks, above capacity {limit}")
        for t in route:
            if t in seen:
                who = "twice by agent" if seen[t] == a else f"by agents {seen[t]} and"
                raise InvalidSolutionError(f"task {t} is visited {who} {a}")
            seen[t] = a
    if len(seen) != problem.n_tasks:
        missing = sorted(set(range(problem.n_tasks)) - seen.keys())
        raise InvalidSolutionError(
            f"{len(missing)} tasks are not assigned to any agent: {missing[:10]}"
        )


def _is_real(value: Any) -> bool:
    """A real number (numpy scalars included) that is not a bool."""
    return isinstance(value, (numbers.Real, np.floating, np.integer)) and not isinstance(
        value, (bool, np.bool_)
    )


def _check_metadata(sol: Solution) -> None:
    """:class:`InvalidSolutionError` naming the first metadata field of the wrong kind."""
    if not isinstance(sol.status, Status):
        raise InvalidSolutionError(
            f"status must be a Status ({', '.join(s.value for s in Status)}), got {sol.status!r}"
        )
    if not isinstance(sol.method, str):
        raise InvalidSolutionError(f"method must be a str, got {sol.method!r}")
    if not _is_real(sol.cost):
        raise InvalidSolutionError(f"cost must be a real number, got {sol.cost!r}")
    for name in ("bound", "gap"):
        value = getattr(sol, name)
        if value is not None and not (_is_real(value) and math.isfinite(value)):
            raise InvalidSolutionError(f"{name} must be a finite number or None, got {value!r}")
    for name in ("iterations", "messages"):
        value = getattr(sol, name)
        if value is None:
            continue
        if not is_index(value):
            raise InvalidSolutionError(f"{name} must be an integer or None, got {value!r}")
        if value < 0:
            raise InvalidSolutionError(f"{name} {value!r} is negative")
    if not (_is_real(sol.runtime_s) and math.isfinite(sol.runtime_s) and sol.runtime_s >= 0):
        raise InvalidSolutionError(
            f"runtime_s must be a finite number of seconds >= 0, got {sol.runtime_s!r}"
        )
    if not isinstance(sol.info, dict):
        raise InvalidSolutionError(f"info must be a dict, got {sol.info!r}")


def bound_gap_error(
    cost: float, bound: float | None, gap: float | None, status: Status | None = None
) -> str | None:
    """How ``bound``, ``gap`` (and ``status``) contradict ``cost``, in words; ``None`` if they
    agree: a bound above the cost (beyond :data:`BOUND_TOL`), a gap outside ``[0, 1]``, one
    without a bound or other than ``(cost - bound) / cost`` (beyond :data:`GAP_TOL`), or a
    status ``optimal`` whose bound leaves a gap above :data:`OPTIMALITY_TOL`."""
    if bound is not None and not bound <= cost * (1 + BOUND_TOL):
        return f"lower bound {bound!r} is above the cost {cost!r} (or not a number)"
    if gap is not None and not 0 <= gap <= 1:
        return f"gap {gap!r} is not a number in [0, 1]"
    if bound is None:
        return None if gap is None else f"gap {gap!r} needs a bound; bound is None"
    want = 0.0 if cost <= 0 else max(0.0, (cost - bound) / cost)
    if gap is not None and abs(gap - want) > GAP_TOL + OPTIMALITY_TOL * want:
        return f"gap {gap!r} does not match cost {cost!r} and bound {bound!r} (expected {want!r})"
    if status == Status.OPTIMAL and want > OPTIMALITY_TOL + GAP_TOL:
        return (f"status optimal, but bound {bound!r} leaves a gap of {want:.3g} to the cost "
                f"{cost!r} (optimal means a gap of at most {OPTIMALITY_TOL:g})")  # fmt: skip
    return None


@dataclass(frozen=True)
class Solution:
    """A verified allocation: one ordered open route per agent.

    Build one with :meth:`from_routes`, which recomputes the cost from the
    problem; every method reached through :func:`mrta_opt.solve` does.

    Attributes
    ----------
    routes : tuple of tuple of int
        ``routes[i]`` is the ordered task indices agent ``i`` visits.
    cost : float
        Total travel distance, recomputed from ``routes``.
    status : Status
        ``optimal``, ``feasible``, ``time_limit``, ``not_converged``, ...
    method : str
        Name of the method that produced it.
    bound : float or None
        A proven lower bound on the optimum, where the method has one.
    gap : float or None
        ``(cost - bound) / cost`` where a bound is known (0 when cost is 0).
    iterations, messages : int or None
        Consensus rounds and messages sent, for consensus methods.
    runtime_s : float
        Wall time of the solve, including model building.
    info : dict
        Method-specific details (solver version, cut rounds, ...).
    """

    routes: Routes
    cost: float
    status: Status = Status.FEASIBLE
    method: str = ""
    bound: float | None = None
    gap: float | None = None
    iterations: int | None = None
    messages: int | None = None
    runtime_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict, compare=False)

    @classmethod
    def from_routes(
        cls,
        problem: Problem,
        routes: Sequence[Sequence[Any]],
        status: Status | str = Status.FEASIBLE,
        *,
        bound: float | None = None,
        **fields: Any,
    ) -> Solution:
        """Check ``routes`` against ``problem`` and build a solution.

        The cost is recomputed from the routes; ``gap`` follows from ``bound``.

        Raises
        ------
        InvalidSolutionError
            If the routes do not form a valid allocation for ``problem`` (or
            are a set or a mapping, whose order is arbitrary), or if
            ``fields`` name ``cost`` or ``gap`` (computed here). The other
            fields are checked by :meth:`verify`.
        """
        require_problem("Solution.from_routes", problem)
        if status not in {s.value for s in Status} and not isinstance(status, Status):
            raise InvalidSolutionError(
                f"status must be one of {', '.join(s.value for s in Status)}, got {status!r}"
            )
        computed = [name for name in _COMPUTED_FIELDS if name in fields]
        if computed:
            raise InvalidSolutionError(
                f"Solution.from_routes computes {', '.join(computed)} from the routes and "
                "the bound; do not pass it"
            )
        clean = normalize_routes(routes)
        check_routes(problem, clean)
        cost = problem.total_cost(clean)
        gap = None
        if bound is not None:
            if isinstance(bound, bool) or not isinstance(bound, numbers.Real):
                raise InvalidSolutionError(f"bound must be a real number or None, got {bound!r}")
            bound = float(bound)
            if not math.isfinite(bound):
                raise InvalidSolutionError(f"bound must be a finite number, got {bound!r}")
            if bound > cost * (1 + BOUND_TOL):
                raise InvalidSolutionError(
                    f"lower bound {bound!r} exceeds the cost of the routes {cost!r}"
                )
            gap = 0.0 if cost <= 0 else max(0.0, (cost - bound) / cost)
        return cls(routes=clean, cost=cost, status=Status(status), bound=bound, gap=gap, **fields)

    # -- checks -----------------------------------------------------------
    def verify(self, problem: Problem, rel_tol: float = 1e-9) -> None:
        """Check that this solution is a valid allocation for ``problem``.

        Raises
        ------
        InvalidSolutionError
            Naming what is wrong: wrong number of routes, a task missing,
            visited twice or out of range, capacity exceeded, a stored
            cost that differs (relatively, by more than ``rel_tol``) from the
            cost of the routes, a bound above the cost (beyond
            :data:`BOUND_TOL`) or not finite, a gap outside ``[0, 1]``, one
            that is not ``(cost - bound) / cost`` or is given without a bound,
            a status ``optimal`` whose bound leaves a gap above
            :data:`OPTIMALITY_TOL`, a status that is not a :class:`Status`, or
            a field of the wrong kind (a non-numeric bound, gap or cost,
            iterations or messages that are not integers >= 0, a runtime
            that is not a number of seconds >= 0, info that is not a dict).
        """
        require_problem("Solution.verify", problem)
        if isinstance(rel_tol, bool) or not isinstance(rel_tol, numbers.Real) or not (
            0 <= rel_tol < 1
        ):
            raise InvalidOptionError(f"Solution.verify: rel_tol must be a number in [0, 1), "
                                     f"got {rel_tol!r}")  # fmt: skip
        check_routes(problem, normalize_routes(self.routes))
        _check_metadata(self)
        actual = problem.total_cost(self.routes)
        # relative only: an absolute slack would excuse any cost at small scales
        if not math.isclose(actual, self.cost, rel_tol=rel_tol, abs_tol=0.0):
            raise InvalidSolutionError(
                f"stored cost {self.cost!r} differs from the cost of the routes {actual!r}"
            )
        wrong = bound_gap_error(actual, self.bound, self.gap, self.status)
        if wrong is not None:
            raise InvalidSolutionError(wrong)

    def percent_optimality(self, optimal_cost: float) -> float:
        """Percent optimality ``eta = 100 * D* / D_hat``.

        Parameters
        ----------
        optimal_cost : float
            ``D*``, the optimal (or best known) cost.

        Raises
        ------
        InvalidOptionError
            If ``optimal_cost`` is not a real number (a ``TypeError``).
        InvalidSolutionError
            If it is NaN, infinite, too large for a float, negative, or so
            large against this cost that the percentage is not a finite
            number (a ``ValueError``).
        """
        if not _is_real(optimal_cost):
            raise InvalidOptionError(f"optimal_cost must be a real number, got {optimal_cost!r}")
        try:
            reference = float(optimal_cost)
        except OverflowError:  # an int beyond the float range
            raise InvalidSolutionError(
                f"optimal_cost must be finite and >= 0, got an int of {len(str(optimal_cost))} "
                "digits, beyond the float range"
            ) from None
        if reference < 0 or not math.isfinite(reference):
            raise InvalidSolutionError(
                f"optimal_cost must be finite and >= 0, got {optimal_cost!r}"
            )
        if self.cost <= 0:
            return 100.0
        eta = 100.0 * reference / self.cost
        if not math.isfinite(eta):
            raise InvalidSolutionError(
                f"optimal_cost {optimal_cost!r} over the cost {self.cost!r} is not a finite "
                "percentage"
            )
        return eta

    # -- convenience --------------------------------------------------------
    @property
    def assignment(self) -> np.ndarray:
        """Agent index per task (``-1`` if unassigned), shape ``(n_tasks,)``."""
        n = sum(len(r) for r in self.routes)
        out = np.full(n, -1, dtype=np.intp)
        for a, route in enumerate(self.routes):
            out[list(route)] = a
        return out

    def summary(self) -> str:
        """One line: method, status, cost, and the metadata that is set."""
        parts = [f"{self.method or 'solution'}: {self.status.value}", f"cost={self.cost:.4f}"]
        if self.bound is not None:
            parts.append(f"bound={self.bound:.4f} gap={100 * (self.gap or 0):.3f}%")
        if self.iterations is not None:
            parts.append(f"iterations={self.iterations}")
        if self.messages is not None:
            parts.append(f"messages={self.messages}")
        parts.append(f"runtime={self.runtime_s:.3f}s")
        return " ".join(parts)

    def plot(
        self,
        problem: Problem,
        ax: Axes | None = None,
        title: str | None = None,
        *,
        labels: bool | str = False,
        arrows: bool = True,
        legend: bool | None = None,
    ) -> Axes:
        """Draw agents, tasks and routes with matplotlib; returns the axes.

        Each agent's route is drawn in its own colour (neighbouring agents get
        clearly different hues), with arrows in the order the tasks are done.

        Parameters
        ----------
        problem : Problem
            The problem the routes belong to.
        ax : matplotlib Axes, optional
            Where to draw; a new 6 x 6 inch figure by default.
        title : str, optional
            Default (``None``): method and cost; ``""`` leaves the title empty.
        labels : bool or {'agents', 'tasks'}
            Write agent numbers (``a0``, ...) and task numbers beside the
            markers: ``True`` both, or only the one named.
        arrows : bool
            Arrow heads on every leg, showing the route order.
        legend : bool, optional
            One entry per agent (its task count and route length), plus
            tasks; default on up to 12 agents.

        Save the figure with ``ax.figure.savefig("routes.png", dpi=150)``.

        Raises
        ------
        InvalidOptionError
            For ``labels``, ``arrows`` or ``legend`` of the wrong kind (``1``
            or ``"no"`` is not a bool), a ``title`` that is not a str, or an
            ``ax`` that is not matplotlib Axes.
        InvalidSolutionError
            If the routes are not of ``problem``.
        """
        from mrta_opt.plotting import plot_routes

        shown = f"{self.method or 'solution'}: cost {self.cost:.2f}" if title is None else title
        return plot_routes(self.routes, problem, ax, shown, labels=labels, arrows=arrows,
                           legend=legend)  # fmt: skip

