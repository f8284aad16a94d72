"""What every backend provides: a session that solves a MilpModel and takes cuts."""

from __future__ import annotations

import importlib
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mrta_opt.backends.capabilities import SolverOptions, check_solver_options
from mrta_opt.errors import InvalidOptionError, SolverUnavailableError
from mrta_opt.formulation.model import MilpModel

__all__ = [
    "BACKENDS",
    "NativeModelSession",
    "RowBlock",
    "Session",
    "SolveRequest",
    "SolveResult",
    "available_backends",
    "open_session",
    "require",
    "row_senses",
]


#: rows to append: ``(A, lo, hi)`` with ``lo <= A x <= hi``
RowBlock = tuple[sp.csr_matrix, NDArray[np.float64], NDArray[np.float64]]


@dataclass(frozen=True)
class SolveResult:
    """One solver run.

    Attributes
    ----------
    status : str
        ``"optimal"``, ``"time_limit"``, ``"infeasible"`` or ``"error"``.
    values : ndarray or None
        Column values of the best point found (``None`` when there is none).
    objective : float or None
        Objective of ``values``.
    bound : float or None
        A proven lower bound on this model's optimum, if the solver reports one.
    nodes : int or None
        Branch-and-bound nodes, if reported.
    reduced_costs : ndarray or None
        Column reduced costs of an optimal LP, if the backend gives them.
    """

    status: str
    values: NDArray[np.float64] | None
    objective: float | None
    bound: float | None
    nodes: int | None = None
    reduced_costs: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class SolveRequest:
    """What :meth:`Session.solve` was asked for.

    Attributes
    ----------
    relax : bool
        LP relaxation instead of the MILP.
    time_limit : float or None
        Seconds, ``None`` for no limit.
    mip_gap : float
        Relative MILP gap.
    warm_start : ndarray or None
        Full column vector to start from (only where the backend takes one).
    """

    relax: bool = False
    time_limit: float | None = None
    mip_gap: float = 0.0
    warm_start: NDArray[np.float64] | None = None


class Session(ABC):
    """A model loaded into one solver; rows can be appended between solves.

    Parameters
    ----------
    model : MilpModel
        The model; :meth:`add_rows` appends to it too.
    solver : str or None
        Backend-specific solver choice (``None``: the backend's default).
    threads : int or None
        Solver threads (``None``: the solver's default).
    presolve : bool or None
        Presolve on or off (``None``: the solver's default).

    Raises
    ------
    InvalidOptionError
        For an unknown solver, or a ``threads`` / ``presolve`` value this
        backend and solver cannot honour
        (:func:`~mrta_opt.backends.capabilities.check_solver_options`).

    Attributes
    ----------
    capabilities : SolverOptions
        What this backend and solver do with threads, presolve and warm
        starts (:data:`~mrta_opt.backends.capabilities.SOLVER_OPTIONS`).
    """

    backend: str = ""
    default_solver: str = ""
    solvers: tuple[str, ...] = ()

    def __init__(
        self,
        model: MilpModel,
        *,
        solver: str | None = None,
        threads: int | None = None,
        presolve: bool | None = None,
    ):
        self.model = model
        self.solver = solver or self.default_solver
        if self.solvers and self.solver not in self.solvers:
            raise InvalidOptionError(
                f"backend {self.backend!r} has no solver {self.solver!r}; "
                f"its solvers are: {', '.join(self.solvers)}"
            )
        self.capabilities: SolverOptions = check_solver_options(
            self.backend, self.solver, threads=threads, presolve=presolve, where="session"
        )
        self.threads = threads
        self.presolve = presolve
        self._open()

    @abstractmethod
    def _open(self) -> None:
        """Set up what the backend needs once the options are checked (its solver, option
        dicts); raise :class:`~mrta_opt.errors.SolverUnavailableError` if it is missing."""

    @property
    def takes_warm_start(self) -> bool:
        """Whether the MIP solves of this backend and solver take a start point."""
        return self.capabilities.warm_start

    @property
    @abstractmethod
    def version(self) -> str:
        """Solver name and version, e.g. ``"HiGHS 1.16.0"``."""

    def add_rows(
        self, rows: sp.csr_matrix, lo: NDArray[np.float64], hi: NDArray[np.float64]
    ) -> None:
        """Append rows to the model and to the loaded solver model(s)."""
        self.model.add_rows(rows, lo, hi)
        self._rows_added(sp.csr_matrix(rows), np.asarray(lo), np.asarray(hi))

    def _rows_added(
        self, rows: sp.csr_matrix, lo: NDArray[np.float64], hi: NDArray[np.float64]
    ) -> None:
        """Forward new rows to native models; the default rebuilds on next solve."""
        return None

    def solve(
        self,
        *,
        relax: bool = False,
        time_limit: float | None = None,
        mip_gap: float = 0.0,
        warm_start: NDArray[np.float64] | None = None,
    ) -> SolveResult:
        """Solve the model (its LP relaxation with ``relax=True``).

        Parameters
        ----------
        relax : bool
            Solve the LP relaxation instead of the MILP.
        time_limit : float, optional
            Seconds for this solve.
        mip_gap : float
            Relative gap at which the MILP solve may stop.
        warm_start : ndarray, optional
            A full column vector to start from (MILP only; ignored for an LP).

        Raises
        ------
        InvalidOptionError
            For a MILP warm start on a backend and solver that take none
            (:attr:`takes_warm_start`), or a ``time_limit`` or MILP
            ``mip_gap > 0`` they cannot honour
            (:func:`~mrta_opt.backends.capabilities.check_solver_options`).
        """
        if warm_start is not None and not relax and not self.takes_warm_start:
            raise InvalidOptionError(
                f"session: backend {self.backend!r} with solver {self.solver!r} cannot take a "
                "warm start; solve without one, or use backend='highs'"
            )
        check_solver_options(
            self.backend,
            self.solver,
            mip_gap=0.0 if relax else mip_gap,
            time_limit=time_limit,
            where="session",
        )
        return self._solve(SolveRequest(relax, time_limit, float(mip_gap), warm_start))

    @abstractmethod
    def _solve(self, request: SolveRequest) -> SolveResult:
        """Run the solver on the model as it stands (rows added so far included)."""

    def result(
        self,
        request: SolveRequest,
        status: str,
        values: NDArray[np.float64] | None,
        solver_bound: float | None = None,
        nodes: int | None = None,
        reduced_costs: NDArray[np.float64] | None = None,
    ) -> SolveResult:
        """A :class:`SolveResult` from a status and a point.

        The objective is recomputed from ``values``; the bound is the
        solver's (MILP only, when finite), else the objective of a proven
        optimum (an LP, or a MILP at gap 0).
        """
        objective = self.model.objective(values) if values is not None else None
        bound = None if request.relax else finite_or_none(solver_bound)
        if bound is None and status == "optimal" and (request.relax or request.mip_gap == 0):
            bound = objective
        return SolveResult(status, values, objective, bound, nodes, reduced_costs)


class NativeModelSession(Session):
    """A session that keeps a native model per ``relax`` and appends new rows to each.

    Subclasses say how to build a native model (:meth:`_build`) and how to
    add rows to one (:meth:`_append`); :meth:`native` builds on first use.
    """

    def _open(self) -> None:
        self._built: dict[bool, Any] = {}

    def native(self, relax: bool) -> Any:
        """The native model of the MILP (or, with ``relax``, of its LP relaxation)."""
        if relax not in self._built:
            self._built[relax] = self._build(relax)
        return self._built[relax]

    @abstractmethod
    def _build(self, relax: bool) -> Any:
        """A native model of ``self.model``, rows so far included."""

    @abstractmethod
    def _append(self, native: Any, rows: RowBlock, first: int) -> None:
        """Add ``rows = (A, lo, hi)`` (model rows ``first``, ``first + 1``, ...) to ``native``."""

    def _rows_added(
        self, rows: sp.csr_matrix, lo: NDArray[np.float64], hi: NDArray[np.float64]
    ) -> None:
        first = self.model.n_rows - rows.shape[0]
        for native in self._built.values():
            self._append(native, (rows, lo, hi), first)


# name -> (module, class, pip package that provides it)
BACKENDS: dict[str, tuple[str, str, str]] = {
    "highs": ("mrta_opt.backends.highs", "HighsSession", "highspy"),
    "pyomo": ("mrta_opt.backends.pyomo_backend", "PyomoSession", "pyomo"),
    "cvxpy": ("mrta_opt.backends.cvxpy_backend", "CvxpySession", "cvxpy"),
    "pulp": ("mrta_opt.backends.pulp_backend", "PulpSession", "pulp"),
    "scip": ("mrta_opt.backends.scip", "ScipSession", "pyscipopt"),
}


def require(module: str, package: str, what: str) -> object:
    """Import ``module`` or raise :class:`SolverUnavailableError` naming ``package``."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise SolverUnavailableError(
            f"{what} needs the Python package {package!r}, which is not installed; "
            f"install it with `pip install {package}`"
        ) from None


def backend_solvers(backend: str) -> tuple[str, ...]:
    """The solver names ``backend`` takes (its session class's ``solvers``; light to import)."""
    module, cls, _ = BACKENDS[backend]
    return getattr(importlib.import_module(module), cls).solvers


def available_backends() -> tuple[str, ...]:
    """Backends whose Python package is importable here."""
    out = []
    for name, (_, _, package) in BACKENDS.items():
        if importlib.util.find_spec(package) is not None:
            out.append(name)
    return tuple(out)


def open_session(
    model: MilpModel,
    backend: str = "highs",
    *,
    solver: str | None = None,
    threads: int | None = None,
    presolve: bool | None = None,
) -> Session:
    """Load ``model`` into ``backend``.

    Parameters
    ----------
    model : MilpModel
        The model.
    backend : str
        A name of :data:`BACKENDS`.
    solver : str, optional
        The backend's solver (``None``: its default).
    threads : int, optional
        Solver threads (``None``: the solver's default).
    presolve : bool, optional
        Presolve on or off (``None``: the solver's default).

    Raises
    ------
    InvalidOptionError
        For an unknown backend or solver, naming the available ones, or a
        ``threads`` / ``presolve`` value the pair cannot honour (checked
        before the backend is imported).
    SolverUnavailableError
        If the backend's package is not installed (says what to install).
    """
    if backend not in BACKENDS:
        raise InvalidOptionError(
            f"unknown backend {backend!r}; available backends: {', '.join(BACKENDS)} "
            f"(installed here: {', '.join(available_backends())})"
        )
    check_solver_options(backend, solver, threads=threads, presolve=presolve, where="session")
    module, cls, package = BACKENDS[backend]
    require(package, package, f"backend {backend!r}")
    session_cls = getattr(importlib.import_module(module), cls)
    return session_cls(model, solver=solver, threads=threads, presolve=presolve)


def row_senses(
    lo: NDArray[np.float64], hi: NDArray[np.float64]
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
    """Masks of equality rows, rows with a finite upper side, with a finite lower side.

    A ranged row is in both the upper and the lower mask.
    """
    lo, hi = np.asarray(lo), np.asarray(hi)
    eq = np.isfinite(lo) & np.isfinite(hi) & (lo == hi)
    upper = np.isfinite(hi) & ~eq
    lower = np.isfinite(lo) & ~eq
    return eq, upper, lower


def remaining(deadline: float | None, now: float) -> float | None:
    """Seconds left to ``deadline`` (``None``: no limit), never below a small floor."""
    if deadline is None:
        return None
    return max(0.01, deadline - now)


def finite_or_none(value: float | None) -> float | None:
    """``value`` if it is a finite float, else ``None``."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None
