"""The options of ``solve(p, "milp", ...)``: the formulations, the thread limit, one check.

Kept apart from :mod:`mrta_opt.cut_loop` so that whatever checks a milp
request before solving (the method, lower bounds, dataset builds,
missions) reads the same rules without the exact engine.
"""

from __future__ import annotations

from typing import Any

from mrta_opt.backends.base import BACKENDS, backend_solvers
from mrta_opt.errors import InvalidOptionError
from mrta_opt.formulation import FORMULATIONS
from mrta_opt.registry import check_bool, check_choice, check_int, check_number

__all__ = ["FORMULATION_CHOICES", "MAX_THREADS", "SP_FORMULATION", "check_milp_options"]

#: the route (set-partitioning) formulation, solved by :mod:`mrta_opt.sp` on HiGHS
SP_FORMULATION = "sp"

#: what ``formulation=`` accepts: ``"auto"``, the model variants and ``"sp"``
FORMULATION_CHOICES: tuple[str, ...] = ("auto", *FORMULATIONS, SP_FORMULATION)
#: the most solver threads an option may ask for (more cores than a large server has); a
#: typo far beyond it (threads=100000) makes HiGHS hang or abort the interpreter
MAX_THREADS = 1024


def check_milp_options(
    *,
    formulation: Any = "auto",
    backend: Any = "highs",
    solver: Any = None,
    time_limit: Any = None,
    mip_gap: Any = 0.0,
    threads: Any = None,
    root_cuts: Any = None,
    warm_start: Any = True,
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
        Naming the option and the values it accepts.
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
    check_bool(w, "warm_start", warm_start)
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
