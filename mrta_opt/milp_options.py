"""The options of ``solve(p, "milp", ...)``: the formulations, the thread limit, one check.

Kept apart from :mod:`mrta_opt.cut_loop` so that whatever checks a milp
request before solving (the method, lower bounds, dataset builds,
missions) reads the same rules without the exact engine. What each backend
and solver does with ``threads``, ``presolve``, ``warm_start``, ``mip_gap``
and ``time_limit`` is the table of :mod:`mrta_opt.backends.capabilities`;
:func:`check_milp_options` refuses, before anything is built, an explicit
value the pair cannot honour.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mrta_opt.backends.base import BACKENDS, backend_solvers
from mrta_opt.backends.capabilities import check_solver_options
from mrta_opt.errors import InvalidOptionError
from mrta_opt.formulation import FORMULATIONS
from mrta_opt.registry import check_bool, check_choice, check_int, check_number

__all__ = [
    "FORMULATION_CHOICES",
    "MAX_THREADS",
    "SP_FORMULATION",
    "WARM_START_AUTO",
    "check_milp_options",
    "check_sp_warm_start",
]

#: the route (set-partitioning) formulation, solved by :mod:`mrta_opt.sp` on HiGHS
SP_FORMULATION = "sp"

#: what ``formulation=`` accepts: ``"auto"``, the model variants and ``"sp"``
FORMULATION_CHOICES: tuple[str, ...] = ("auto", *FORMULATIONS, SP_FORMULATION)
#: the most solver threads an option may ask for (more cores than a large server has); a
#: typo far beyond it (threads=100000) makes HiGHS hang or abort the interpreter
MAX_THREADS = 1024
#: ``warm_start``'s default: start the MIPs from the incumbent where the backend can
#: (``info["warm_start_applied"]`` says whether it did); ``True`` requires a start
WARM_START_AUTO = "auto"


def check_sp_warm_start(warm_start: Any, presolve: Any) -> None:
    """Refuse ``warm_start=True`` with ``presolve=True`` for formulation ``"sp"``.

    Its MIPs take a start only with HiGHS presolve off: HiGHS 1.16 with
    presolve and a start returned the start as optimal
    (:func:`mrta_opt.sp.master.solve_route_mip`).

    Raises
    ------
    InvalidOptionError
        Saying which values to pass instead.
    """
    if warm_start is True and presolve is not None and bool(presolve):
        raise InvalidOptionError(
            "milp: formulation 'sp' starts its MIPs from the incumbent only with HiGHS "
            "presolve off, so warm_start=True cannot go with presolve=True; pass "
            "presolve=False or None (None turns it off for the start), or "
            f"warm_start={WARM_START_AUTO!r} or False"
        )


def check_milp_options(
    *,
    formulation: Any = "auto",
    backend: Any = "highs",
    solver: Any = None,
    time_limit: Any = None,
    mip_gap: Any = 0.0,
    threads: Any = None,
    root_cuts: Any = None,
    warm_start: Any = WARM_START_AUTO,
    presolve: Any = None,
    max_columns: Any = None,
) -> None:
    """Check every option of ``solve(p, "milp", ...)`` before anything is built.

    Parameters
    ----------
    formulation, backend, solver, time_limit, mip_gap, threads, root_cuts, warm_start, presolve
        As for :func:`mrta_opt.algorithms.milp.solve_milp`.
    max_columns
        As for :func:`mrta_opt.algorithms.milp.solve_milp`.

    Raises
    ------
    InvalidOptionError
        Naming the option and the values it accepts; or naming the backend,
        the solver and the option when the pair cannot honour an explicit
        ``threads``, ``presolve``, ``warm_start=True``, ``mip_gap > 0`` or
        ``time_limit``
        (:func:`~mrta_opt.backends.capabilities.check_solver_options`).
    """
    w = "milp"
    check_choice(w, "formulation", formulation, FORMULATION_CHOICES)
    check_choice(w, "backend", backend, BACKENDS)
    if solver is not None and not isinstance(solver, str):
        raise InvalidOptionError(
            f"milp: option solver={solver!r} is invalid; accepted: None or a solver name (str)"
        )
    check_number(w, "time_limit", time_limit, low=0.0, low_open=True, allow_none=True)
    check_number(w, "mip_gap", mip_gap, low=0.0, high=1.0, high_open=True)
    check_int(w, "threads", threads, minimum=1, maximum=MAX_THREADS, allow_none=True)
    for name, value in (("root_cuts", root_cuts), ("presolve", presolve)):
        if value is not None:
            check_bool(w, name, value)
    if not (isinstance(warm_start, str) and warm_start == WARM_START_AUTO):
        if not isinstance(warm_start, (bool, np.bool_)):
            raise InvalidOptionError(
                f"milp: option warm_start={warm_start!r} is invalid; accepted: True, False "
                f"or {WARM_START_AUTO!r}"
            )
        warm_start = bool(warm_start)
    check_int(w, "max_columns", max_columns, minimum=1, allow_none=True)
    if formulation == SP_FORMULATION and (backend != "highs" or solver not in (None, "highs")):
        raise InvalidOptionError(
            "formulation 'sp' runs on HiGHS through highspy: use backend='highs' "
            f"(solver None or 'highs'), got backend={backend!r}, solver={solver!r}"
        )
    if solver is not None and solver not in (names := backend_solvers(backend)):
        raise InvalidOptionError(
            f"milp: backend {backend!r} has no solver {solver!r}; its solvers are: "
            f"{', '.join(names)}"
        )
    check_solver_options(
        backend,
        solver,
        threads=threads,
        presolve=presolve,
        warm_start=warm_start is True,
        mip_gap=mip_gap,
        time_limit=time_limit,
    )
    if formulation == SP_FORMULATION:
        check_sp_warm_start(warm_start, presolve)
