"""HiGHS through ``highspy`` directly: the model passed in one call, warm re-solves."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mrta_opt.backends.base import Session, SolveRequest, SolveResult
from mrta_opt.backends.capabilities import DEFAULT_SOLVERS
from mrta_opt.errors import PathError
from mrta_opt.formulation.model import MilpModel

__all__ = [
    "HighsSession",
    "model_status",
    "new_highs",
    "sync_scheduler",
    "use_threads",
    "write_model",
]

_banner_shown = False
_scheduler_threads = 0  # threads the global HiGHS scheduler runs with (0: its default)


def new_highs() -> Any:
    """A silent ``highspy.Highs`` (its banner, printed on first construction, is dropped)."""
    global _banner_shown
    import highspy

    if _banner_shown:
        h = highspy.Highs()
    else:
        sys.stdout.flush()
        saved = os.dup(1)
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 1)
            h = highspy.Highs()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
            os.close(devnull)
        _banner_shown = True
    h.setOptionValue("output_flag", False)
    return h


def model_status(h: Any) -> str:
    """The toolkit's name for the status of ``h``'s last run.

    ``"optimal"``, ``"time_limit"`` (the limit or an interrupt), ``"infeasible"``,
    else ``"error"``.
    """
    import highspy

    return {
        highspy.HighsModelStatus.kOptimal: "optimal",
        highspy.HighsModelStatus.kTimeLimit: "time_limit",
        highspy.HighsModelStatus.kInterrupt: "time_limit",
        highspy.HighsModelStatus.kInfeasible: "infeasible",
    }.get(h.getModelStatus(), "error")


def sync_scheduler(threads: int | None) -> int:
    """Make HiGHS's global scheduler run ``threads`` threads; the value of the ``threads`` option.

    The scheduler is shared by every ``highspy.Highs`` of the process (PuLP's,
    Pyomo's and cvxpy's too), and a run asking for another count than the one
    it was started with fails (``kError``); so it is restarted when the count
    changes. Call this before a run that sets a thread count.

    Parameters
    ----------
    threads : int or None
        The count (``None``: HiGHS's default).

    Returns
    -------
    int
        What to set as the ``threads`` option (``0``: HiGHS's default).
    """
    global _scheduler_threads
    import highspy

    wanted = 0 if threads is None else int(threads)
    if wanted != _scheduler_threads:
        highspy.Highs.resetGlobalScheduler(True)
        _scheduler_threads = wanted
    return wanted


def use_threads(h: Any, threads: int | None) -> None:
    """Set ``threads`` on ``h``, restarting the global scheduler when the count changes
    (:func:`sync_scheduler`; every ``highspy.Highs`` of the process must go through it)."""
    h.setOptionValue("threads", sync_scheduler(threads))


def _pass(h: Any, model: MilpModel, integer: bool) -> None:
    A = sp.csc_matrix(model.A)
    integrality = model.integer.astype(np.int32) if integer else np.zeros(model.n_cols, np.int32)
    h.passModel(
        model.n_cols,
        model.n_rows,
        int(A.nnz),
        1,  # column-wise
        1,  # minimise
        0.0,
        model.c,
        model.col_lo,
        model.col_hi,
        model.row_lo,
        model.row_hi,
        A.indptr.astype(np.int32),
        A.indices.astype(np.int32),
        A.data.astype(np.float64),
        integrality,
    )


def write_model(
    model: MilpModel,
    path: str | os.PathLike[str],
    *,
    header: str = "",
    sources: Iterable[str | os.PathLike[str]] = (),
) -> Path:
    """Write ``model`` as an MPS (``.mps``) or CPLEX LP (``.lp``) file for any solver.

    The costs are written as they are (``mrta_opt.backends.write_model``
    writes them in mission units, with a header saying so). The file is
    written atomically (:func:`mrta_opt.files.atomic_write`), ``header``
    (comment lines, ending in a newline) first.

    Raises
    ------
    PathError
        For a name without ``.mps`` / ``.lp`` (any case), an output that is
        not a regular file or new name, one of ``sources``, or a write that
        HiGHS reports as failed.
    """
    from mrta_opt.files import atomic_write

    suffix = Path(os.fspath(path)).suffix.lower()
    if suffix not in (".mps", ".lp"):
        raise PathError(f"{path}: a model is written as '.mps' or '.lp', got {suffix or 'none'!r}")
    h = new_highs()
    _pass(h, model, integer=True)
    for k, name in enumerate(model.column_names()):
        h.passColName(k, name.replace("[", "(").replace("]", ")"))
    for k, name in enumerate(model.row_names()):
        h.passRowName(k, name.replace("[", "(").replace("]", ")"))

    def write(tmp: Path) -> None:
        # HiGHS picks the format by the suffix: give it the lower-case one
        raw = tmp.with_name(tmp.name[: len(tmp.name) - len(tmp.suffix)] + ".raw" + suffix)
        try:
            status = h.writeModel(str(raw))
            if str(status) == "HighsStatus.kError" or not raw.is_file():
                raise PathError(f"{path}: HiGHS could not write the model ({status})")
            body = raw.read_text(encoding="utf-8")
        finally:
            raw.unlink(missing_ok=True)
        tmp.write_text(header + body, encoding="utf-8")

    return atomic_write(path, write, sources=sources)


class HighsSession(Session):
    """HiGHS LP and MIP solves of one model; cuts are added as rows to both."""

    backend = "highs"
    default_solver = DEFAULT_SOLVERS["highs"]
    solvers = ("highs",)

    def _open(self) -> None:
        self._lp: Any = None
        self._mip: Any = None
        # HiGHS options set before every run (e.g. {"presolve": "off"})
        self.options: dict[str, Any] = {}
        if self.presolve is not None:
            self.options["presolve"] = "on" if self.presolve else "off"

    @property
    def version(self) -> str:
        h = self._lp if self._lp is not None else self._mip
        if h is None:
            h = new_highs()
        return f"HiGHS {h.version()}"

    def _rows_added(
        self, rows: sp.csr_matrix, lo: NDArray[np.float64], hi: NDArray[np.float64]
    ) -> None:
        for h in (self._lp, self._mip):
            if h is not None:
                h.addRows(
                    rows.shape[0],
                    lo,
                    hi,
                    int(rows.nnz),
                    rows.indptr.astype(np.int32),
                    rows.indices.astype(np.int32),
                    rows.data.astype(np.float64),
                )

    def _highs(self, relax: bool) -> Any:
        if relax:
            if self._lp is None:
                self._lp = new_highs()
                _pass(self._lp, self.model, integer=False)
            return self._lp
        if self._mip is None:
            self._mip = new_highs()
            _pass(self._mip, self.model, integer=True)
        return self._mip

    def _solve(self, request: SolveRequest) -> SolveResult:

        relax, time_limit = request.relax, request.time_limit
        mip_gap, warm_start = request.mip_gap, request.warm_start

        h = self._highs(relax)
        use_threads(h, self.threads)
        for key, value in self.options.items():
            h.setOptionValue(key, value)
        h.setOptionValue("time_limit", float("inf") if time_limit is None else float(time_limit))
        if not relax:
            h.setOptionValue("mip_rel_gap", float(mip_gap))
            if warm_start is not None:
                idx = np.arange(self.model.n_cols, dtype=np.int32)
                h.setSolution(self.model.n_cols, idx, np.asarray(warm_start, dtype=np.float64))
        h.run()
        info = h.getInfo()
        status = model_status(h)
        has_point = int(info.primal_solution_status) == 2
        values = np.array(h.getSolution().col_value) if has_point else None
        if relax:
            rc = None
            if status == "optimal" and int(info.dual_solution_status) == 2:
                rc = np.array(h.getSolution().col_dual)
            return self.result(request, status, values, reduced_costs=rc)
        return self.result(request, status, values, info.mip_dual_bound, int(info.mip_node_count))
