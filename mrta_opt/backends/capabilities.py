"""What each backend and solver does with threads, presolve, warm starts, gaps and limits.

:data:`SOLVER_OPTIONS` is the one table of it. :func:`check_solver_options`
reads it to refuse, before anything is built or solved, an option value a
(backend, solver) pair cannot honour
(:func:`mrta_opt.milp_options.check_milp_options` and every
:class:`~mrta_opt.backends.base.Session` call it); the sessions read it to
know whether their MIP solves take a start point.

What the libraries take (threads; presolve; warm start; relative MIP gap;
time limit), read from the installed ones (cvxopt's and CyLP's, not
installed here, from their sources), and so what each session passes on:

* ``highs`` / ``highs``: HiGHS ``threads``; ``presolve``; ``Highs.setSolution``;
  ``mip_rel_gap``; ``time_limit``.
* ``pulp`` / ``CBC``: ``PULP_CBC_CMD(threads=, presolve=, warmStart=True,
  gapRel=, timeLimit=)``.
* ``pulp`` / ``HiGHS``: ``pulp.HiGHS(threads=, gapRel=, timeLimit=)``; the
  HiGHS ``presolve`` option (PuLP passes extra keywords to
  ``setOptionValue``); **no warm start**: PuLP's HiGHS API gives HiGHS no
  start point.
* ``pyomo`` / ``appsi_highs``: ``highs_options`` ``threads`` and
  ``presolve``; ``solve(warmstart=True)`` (``Highs.setSolution`` of the
  variable values); ``config.mip_gap``; ``solve(timelimit=)``.
* ``pyomo`` / ``highs``: ``config.threads``; ``solver_options``
  ``presolve``; ``config.warmstart_discrete_vars`` (a partial start on the
  integer columns, completed by HiGHS); ``config.rel_gap``;
  ``config.time_limit``.
* ``pyomo`` / ``cbc``, ``gurobi``, ``cplex``: the shell solvers' own
  thread, presolve and gap options (``threads`` / ``presolve`` /
  ``ratioGap``, ``Threads`` / ``Presolve`` / ``MIPGap``, ``threads`` /
  ``preprocessing_presolve`` / ``mip_tolerances_mipgap``);
  ``solve(warmstart=True)``; the time limit as ``solve(timelimit=)``
  (CBC ``-sec``, CPLEX ``set timelimit``), for Gurobi as its ``TimeLimit``
  (Pyomo's Gurobi plugins do not translate ``timelimit``).
* ``pyomo`` / ``scip``: one thread; ``presolving/maxrounds``; **no warm
  start** (Pyomo's SCIP plugin is not warm-start capable); ``limits/gap``;
  ``solve(timelimit=)`` (``limits/time``).
* ``pyomo`` / ``glpk``: one thread; **no presolve switch, no warm start**;
  ``mipgap`` (``glpsol --mipgap``); ``solve(timelimit=)`` (``--tmlim``).
* ``cvxpy`` / ``HIGHS``: HiGHS ``threads`` and ``presolve``; **no warm
  start** (cvxpy restarts HiGHS only from its own last solve of the same
  problem, never from a given point); ``mip_rel_gap``; ``time_limit``.
* ``cvxpy`` / ``SCIP``: one thread; ``scip_params``
  ``presolving/maxrounds``; **no warm start**; ``limits/gap``;
  ``limits/time``.
* ``cvxpy`` / ``GLPK_MI``: one thread; **no presolve switch** (cvxopt's
  ``glpk.ilp`` always presolves), **no warm start**; cvxopt's ``mip_gap``
  and ``tm_lim`` (milliseconds).
* ``cvxpy`` / ``CBC``: one thread; **no presolve switch, no warm start**;
  CyLP's ``allowableFractionGap`` (``allowableGap`` is CBC's absolute gap);
  **no time limit**: cvxpy sets only CLP's tolerance and iteration options
  on the LP solves (CyLP's ``maximumSeconds`` would reach the branch and
  bound alone, and every cut loop solves LPs under the limit).
* ``scip`` / ``scip``: one thread (SCIP's tree search is sequential);
  ``presolving/maxrounds``; ``Model.addSol``; ``limits/gap``;
  ``limits/time``.

"One thread": the solver runs a single thread whatever it is told, so
``threads=1`` holds and a larger count is refused. ``mip_gap=0.0`` (the
default) proves optimality: every pair's MIP solves are given the gap, 0
included, so a solver whose own default is nonzero (HiGHS, Gurobi and
CPLEX: 1e-4) closes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from mrta_opt.errors import InvalidOptionError

__all__ = [
    "DEFAULT_SOLVERS",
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
    mip_gap : bool
        The MIP solves take a relative gap (``0.0`` included, so that the
        default proves optimality); without it a gap above 0 is refused.
    time_limit : bool
        Every solve, LP and MIP, takes a time limit; without it a limit is
        refused.
    """

    max_threads: int | None
    presolve: bool
    warm_start: bool
    mip_gap: bool
    time_limit: bool

    def takes(self, option: str) -> bool:
        """Whether every value of ``option`` is honoured.

        ``option`` is ``"threads"``, ``"presolve"``, ``"warm_start"``,
        ``"mip_gap"`` or ``"time_limit"``.
        """
        return self.max_threads is None if option == "threads" else bool(getattr(self, option))


#: ``(backend, solver) -> SolverOptions`` for every solver a backend names; the columns:
#: max_threads, presolve, warm_start, mip_gap, time_limit
SOLVER_OPTIONS: dict[tuple[str, str], SolverOptions] = {
    ("highs", "highs"): SolverOptions(None, True, True, True, True),
    ("pulp", "CBC"): SolverOptions(None, True, True, True, True),
    ("pulp", "HiGHS"): SolverOptions(None, True, False, True, True),
    ("pyomo", "appsi_highs"): SolverOptions(None, True, True, True, True),
    ("pyomo", "highs"): SolverOptions(None, True, True, True, True),
    ("pyomo", "cbc"): SolverOptions(None, True, True, True, True),
    ("pyomo", "glpk"): SolverOptions(1, False, False, True, True),
    ("pyomo", "scip"): SolverOptions(1, True, False, True, True),
    ("pyomo", "gurobi"): SolverOptions(None, True, True, True, True),
    ("pyomo", "cplex"): SolverOptions(None, True, True, True, True),
    ("cvxpy", "HIGHS"): SolverOptions(None, True, False, True, True),
    ("cvxpy", "SCIP"): SolverOptions(1, True, False, True, True),
    ("cvxpy", "GLPK_MI"): SolverOptions(1, False, False, True, True),
    ("cvxpy", "CBC"): SolverOptions(1, False, False, True, False),
    ("scip", "scip"): SolverOptions(1, True, True, True, True),
}


#: the solver each backend uses when none is named (each session class's ``default_solver``)
DEFAULT_SOLVERS: dict[str, str] = {
    "highs": "highs",
    "pulp": "CBC",
    "pyomo": "appsi_highs",
    "cvxpy": "HIGHS",
    "scip": "scip",
}


def default_solver(backend: str) -> str:
    """The solver ``backend`` uses when none is named (:data:`DEFAULT_SOLVERS`)."""
    return DEFAULT_SOLVERS[backend]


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
    mip_gap: Any = 0.0,
    time_limit: Any = None,
    where: str = "milp",
) -> SolverOptions:
    """Refuse an explicit option value ``backend`` with ``solver`` cannot honour.

    Only what was asked for is checked: ``threads=None`` and
    ``presolve=None`` (the solver's own defaults), ``warm_start=False``
    (no start required), ``mip_gap=0.0`` (prove optimality) and
    ``time_limit=None`` (no limit) always pass.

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
    mip_gap : float
        A relative MIP gap asked for (a number, already checked).
    time_limit : float, optional
        A time limit asked for, in seconds.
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
    if mip_gap is not None and float(mip_gap) > 0.0 and not caps.mip_gap:
        raise InvalidOptionError(
            f"{pair} cannot stop its MIP solves at a gap (mip_gap={mip_gap}); pass mip_gap=0.0 "
            f"(solve to optimality), or {_instead(backend, 'mip_gap')}"
        )
    if time_limit is not None and not caps.time_limit:
        raise InvalidOptionError(
            f"{pair} cannot take a time limit on every solve (time_limit={time_limit}); pass "
            f"time_limit=None, or {_instead(backend, 'time_limit')}"
        )
    return caps
