"""What each backend and solver does with the ``threads``, ``presolve`` and ``warm_start`` options.

:data:`SOLVER_OPTIONS` is the one table of it. :func:`check_solver_options`
reads it to refuse, before anything is built or solved, an option value a
(backend, solver) pair cannot honour
(:func:`mrta_opt.milp_options.check_milp_options` and every
:class:`~mrta_opt.backends.base.Session` call it); the sessions read it to
know whether their MIP solves take a start point.

What the installed libraries take (threads; presolve; warm start), and so
what each session passes on:

* ``highs`` / ``highs``: HiGHS ``threads``; ``presolve``; ``Highs.setSolution``.
* ``pulp`` / ``CBC``: ``PULP_CBC_CMD(threads=, presolve=, warmStart=True)``.
* ``pulp`` / ``HiGHS``: ``pulp.HiGHS(threads=)``; the HiGHS ``presolve``
  option (PuLP passes extra keywords to ``setOptionValue``); **no warm
  start**: PuLP's HiGHS API gives HiGHS no start point.
* ``pyomo`` / ``appsi_highs``: ``highs_options`` ``threads`` and
  ``presolve``; ``solve(warmstart=True)`` (``Highs.setSolution`` of the
  variable values).
* ``pyomo`` / ``highs``: ``config.threads``; ``solver_options``
  ``presolve``; ``config.warmstart_discrete_vars`` (a partial start on the
  integer columns, completed by HiGHS).
* ``pyomo`` / ``cbc``, ``gurobi``, ``cplex``: the shell solvers' own
  thread and presolve options (``threads`` / ``presolve``, ``Threads`` /
  ``Presolve``, ``threads`` / ``preprocessing_presolve``);
  ``solve(warmstart=True)``.
* ``pyomo`` / ``scip``: one thread; ``presolving/maxrounds``; **no warm
  start** (Pyomo's SCIP plugin is not warm-start capable).
* ``pyomo`` / ``glpk``: one thread; **no presolve switch, no warm start**.
* ``cvxpy`` / ``HIGHS``: HiGHS ``threads`` and ``presolve``; **no warm
  start** (cvxpy restarts HiGHS only from its own last solve of the same
  problem, never from a given point).
* ``cvxpy`` / ``SCIP``: one thread; ``scip_params``
  ``presolving/maxrounds``; **no warm start**.
* ``cvxpy`` / ``GLPK_MI``, ``CBC``: one thread; **no presolve switch, no
  warm start**.
* ``scip`` / ``scip``: one thread (SCIP's tree search is sequential);
  ``presolving/maxrounds``; ``Model.addSol``.

"One thread": the solver runs a single thread whatever it is told, so
``threads=1`` holds and a larger count is refused.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from mrta_opt.errors import InvalidOptionError

__all__ = [
    "SOLVER_OPTIONS",
    "SolverOptions",
    "check_solver_options",
    "default_solver",
    "solver_options",
]


@dataclass(frozen=True)
class SolverOptions:
    """What one (backend, solver) pair does with the solver options.

    Attributes
    ----------
    max_threads : int or None
        ``None``: the thread count is passed to the solver (any count is
        honoured); ``1``: the solver runs one thread, so ``threads=1`` holds
        and more are refused.
    presolve : bool
        Presolve can be turned on and off.
    warm_start : bool
        The MIP solves take a start point.
    """

    max_threads: int | None
    presolve: bool
    warm_start: bool

    def takes(self, option: str) -> bool:
        """Whether every value of ``option`` is honoured.

        ``option`` is ``"threads"``, ``"presolve"`` or ``"warm_start"``.
        """
        return self.max_threads is None if option == "threads" else bool(getattr(self, option))


#: ``(backend, solver) -> SolverOptions`` for every solver a backend names
SOLVER_OPTIONS: dict[tuple[str, str], SolverOptions] = {
    ("highs", "highs"): SolverOptions(None, True, True),
    ("pulp", "CBC"): SolverOptions(None, True, True),
    ("pulp", "HiGHS"): SolverOptions(None, True, False),
    ("pyomo", "appsi_highs"): SolverOptions(None, True, True),
    ("pyomo", "highs"): SolverOptions(None, True, True),
    ("pyomo", "cbc"): SolverOptions(None, True, True),
    ("pyomo", "glpk"): SolverOptions(1, False, False),
    ("pyomo", "scip"): SolverOptions(1, True, False),
    ("pyomo", "gurobi"): SolverOptions(None, True, True),
    ("pyomo", "cplex"): SolverOptions(None, True, True),
    ("cvxpy", "HIGHS"): SolverOptions(None, True, False),
    ("cvxpy", "SCIP"): SolverOptions(1, True, False),
    ("cvxpy", "GLPK_MI"): SolverOptions(1, False, False),
    ("cvxpy", "CBC"): SolverOptions(1, False, False),
    ("scip", "scip"): SolverOptions(1, True, True),
}


def default_solver(backend: str) -> str:
    """The solver ``backend`` uses when none is named (its session class's ``default_solver``)."""
    from mrta_opt.backends.base import BACKENDS

    module, cls, _ = BACKENDS[backend]
    return str(getattr(importlib.import_module(module), cls).default_solver)


def solver_options(backend: str, solver: str | None = None) -> SolverOptions:
    """What ``backend`` with ``solver`` (``None``: its default) does with the solver options.

    Raises
    ------
    InvalidOptionError
        For a backend or solver the table does not know.
    """
    backends = {b for b, _ in SOLVER_OPTIONS}
    if backend not in backends:
        raise InvalidOptionError(
            f"unknown backend {backend!r}; available backends: {', '.join(sorted(backends))}"
        )
    name = default_solver(backend) if solver is None else solver
    try:
        return SOLVER_OPTIONS[(backend, name)]
    except KeyError:
        names = [s for b, s in SOLVER_OPTIONS if b == backend]
        raise InvalidOptionError(
            f"backend {backend!r} has no solver {name!r}; its solvers are: {', '.join(names)}"
        ) from None


def _instead(backend: str, option: str) -> str:
    """Where ``option`` is honoured: another solver of ``backend``, else backend 'highs'."""
    others = [s for (b, s), caps in SOLVER_OPTIONS.items() if b == backend and caps.takes(option)]
    if others and backend != "highs":
        return f"use solver={others[0]!r} or backend='highs'"
    return "use backend='highs'"


def check_solver_options(
    backend: str,
    solver: str | None = None,
    *,
    threads: Any = None,
    presolve: Any = None,
    warm_start: bool = False,
    where: str = "milp",
) -> SolverOptions:
    """Refuse an explicit option value ``backend`` with ``solver`` cannot honour.

    Only what was asked for is checked: ``threads=None`` and
    ``presolve=None`` (the solver's own defaults) and ``warm_start=False``
    (no start required) always pass.

    Parameters
    ----------
    backend, solver : str
        The pair (``solver=None``: the backend's default).
    threads : int, optional
        A thread count asked for.
    presolve : bool, optional
        A presolve setting asked for.
    warm_start : bool
        Whether a warm start is required (``warm_start=True`` given).
    where : str
        What the options belong to, for the message.

    Returns
    -------
    SolverOptions
        The pair's row of :data:`SOLVER_OPTIONS`.

    Raises
    ------
    InvalidOptionError
        Naming the backend, the solver, the option and what to do instead.
    """
    caps = solver_options(backend, solver)
    name = default_solver(backend) if solver is None else solver
    pair = f"{where}: backend {backend!r} with solver {name!r}"
    if threads is not None and caps.max_threads is not None and threads > caps.max_threads:
        raise InvalidOptionError(
            f"{pair} runs one thread and cannot take threads={threads}; pass threads=1 or "
            f"None, or {_instead(backend, 'threads')}"
        )
    if presolve is not None and not caps.presolve:
        raise InvalidOptionError(
            f"{pair} cannot turn presolve on or off (presolve={presolve}); pass presolve=None "
            f"(the solver's default), or {_instead(backend, 'presolve')}"
        )
    if warm_start and not caps.warm_start:
        raise InvalidOptionError(
            f"{pair} cannot take a warm start; pass warm_start=False (or leave it at 'auto'), "
            f"or {_instead(backend, 'warm_start')}"
        )
    return caps
