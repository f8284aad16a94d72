"""threads, presolve and warm_start: passed to the solver, or refused before anything is built.

Every (backend, solver) pair either hands an explicit option to its solver
or refuses it with an InvalidOptionError naming the backend, the solver and
the option; the default call solves on every backend.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import mrta_opt
from mrta_opt import solve, worlds
from mrta_opt.algorithms import check_request
from mrta_opt.backends import available_backends, open_session
from mrta_opt.errors import InvalidOptionError
from mrta_opt.formulation import build_model


def _tiny() -> mrta_opt.Problem:
    return worlds.random_problem(3, 7, seed=0)


def _need(backend: str) -> None:
    if backend not in available_backends():
        pytest.skip(f"backend {backend!r} is not installed here")


def _need_cvxpy_solver(name: str) -> None:
    cp = pytest.importorskip("cvxpy")
    if name not in cp.installed_solvers():
        pytest.skip(f"cvxpy solver {name!r} is not installed here")


@pytest.fixture
def highs_options(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, Any]]:
    """Every ``(name, value)`` set on any ``highspy.Highs`` (ours, PuLP's, Pyomo's, cvxpy's)."""
    highspy = pytest.importorskip("highspy")
    seen: list[tuple[str, Any]] = []
    original = highspy.Highs.setOptionValue

    def spy(self: Any, name: str, value: Any) -> Any:
        seen.append((name, value))
        return original(self, name, value)

    monkeypatch.setattr(highspy.Highs, "setOptionValue", spy)
    return seen


@pytest.fixture
def highs_starts(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """One entry per ``Highs.setSolution`` call (a MIP start given to HiGHS)."""
    highspy = pytest.importorskip("highspy")
    seen: list[int] = []
    original = highspy.Highs.setSolution

    def spy(self: Any, *args: Any) -> Any:
        seen.append(1)
        return original(self, *args)

    monkeypatch.setattr(highspy.Highs, "setSolution", spy)
    return seen


@pytest.fixture
def nothing_built(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail on any model build or session opened: the check must come first."""

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("a model was built or a session opened before the option check")

    import mrta_opt.cut_loop as cut_loop

    monkeypatch.setattr(cut_loop, "build_model", refuse)
    monkeypatch.setattr(cut_loop, "open_session", refuse)


# (options, backend, solver, option named) that the pair cannot honour
REFUSED = [
    ({"backend": "scip", "threads": 2}, "scip", "scip", "threads"),
    ({"backend": "cvxpy", "solver": "SCIP", "threads": 4}, "cvxpy", "SCIP", "threads"),
    ({"backend": "cvxpy", "solver": "CBC", "threads": 2}, "cvxpy", "CBC", "threads"),
    ({"backend": "pyomo", "solver": "glpk", "threads": 2}, "pyomo", "glpk", "threads"),
    ({"backend": "pyomo", "solver": "scip", "threads": 8}, "pyomo", "scip", "threads"),
    ({"backend": "pyomo", "solver": "glpk", "presolve": True}, "pyomo", "glpk", "presolve"),
    ({"backend": "cvxpy", "solver": "GLPK_MI", "presolve": False}, "cvxpy", "GLPK_MI", "presolve"),
    ({"backend": "cvxpy", "solver": "CBC", "presolve": True}, "cvxpy", "CBC", "presolve"),
    ({"backend": "pulp", "solver": "HiGHS", "warm_start": True}, "pulp", "HiGHS", "warm_start"),
    ({"backend": "cvxpy", "warm_start": True}, "cvxpy", "HIGHS", "warm_start"),
    ({"backend": "cvxpy", "solver": "SCIP", "warm_start": True}, "cvxpy", "SCIP", "warm_start"),
    ({"backend": "pyomo", "solver": "glpk", "warm_start": True}, "pyomo", "glpk", "warm_start"),
    ({"backend": "pyomo", "solver": "scip", "warm_start": True}, "pyomo", "scip", "warm_start"),
]


@pytest.mark.parametrize(("options", "backend", "solver", "option"), REFUSED)
def test_an_option_the_pair_cannot_honour_is_refused_before_anything_is_built(
    nothing_built: None, options: dict[str, Any], backend: str, solver: str, option: str
) -> None:
    with pytest.raises(InvalidOptionError) as caught:
        solve(_tiny(), "milp", **options)
    message = str(caught.value)
    assert f"backend {backend!r}" in message
    assert f"solver {solver!r}" in message
    assert f"{option}=" in message  # the option and the value to pass instead
    assert "backend='highs'" in message  # where it is honoured


@pytest.mark.parametrize(("options", "backend", "solver", "option"), REFUSED)
def test_request_checks_refuse_the_same_options(
    options: dict[str, Any], backend: str, solver: str, option: str
) -> None:
    with pytest.raises(InvalidOptionError, match=f"backend {backend!r} with solver {solver!r}"):
        check_request("milp", options)


def test_sp_warm_start_with_presolve_on_is_refused(nothing_built: None) -> None:
    with pytest.raises(InvalidOptionError, match="formulation 'sp'.*presolve=False"):
        solve(_tiny(), "milp", formulation="sp", warm_start=True, presolve=True)


def test_a_single_threaded_solver_takes_one_thread_and_refuses_more() -> None:
    _need("scip")
    with pytest.raises(InvalidOptionError, match="backend 'scip' with solver 'scip'.*threads=1"):
        solve(_tiny(), "milp", backend="scip", threads=2)
    s = solve(_tiny(), "milp", backend="scip", threads=1)
    assert math.isclose(s.cost, solve(_tiny(), "milp").cost, rel_tol=1e-9)


def test_a_session_refuses_a_warm_start_it_cannot_take() -> None:
    _need("cvxpy")
    model = build_model(_tiny(), "flow")
    session = open_session(model, "cvxpy")
    assert not session.takes_warm_start
    with pytest.raises(InvalidOptionError, match="backend 'cvxpy' with solver 'HIGHS'"):
        session.solve(warm_start=np.zeros(model.n_cols))


def test_open_session_refuses_what_the_solver_cannot_take() -> None:
    model = build_model(_tiny(), "flow")
    with pytest.raises(InvalidOptionError, match="backend 'scip' with solver 'scip'.*threads"):
        open_session(model, "scip", threads=2)


@pytest.mark.parametrize(
    ("backend", "solver"),
    [("pulp", "HiGHS"), ("pyomo", "appsi_highs"), ("pyomo", "highs"), ("cvxpy", "HIGHS")],
)
def test_threads_and_presolve_reach_highs_under_every_layer(
    highs_options: list[tuple[str, Any]], backend: str, solver: str
) -> None:
    _need(backend)
    s = solve(_tiny(), "milp", backend=backend, solver=solver, threads=2, presolve=False)
    assert ("threads", 2) in highs_options
    assert ("presolve", "off") in highs_options
    assert s.info["presolve"] == "off"


def test_a_thread_count_may_change_between_layers_sharing_highs() -> None:
    # HiGHS's scheduler is process-wide: a run asking another count than it
    # started with fails unless it is restarted
    _need("cvxpy")
    best = solve(_tiny(), "milp", threads=2).cost
    s = solve(_tiny(), "milp", backend="cvxpy", formulation="flow", threads=3)
    assert math.isclose(s.cost, best, rel_tol=1e-9)


@pytest.mark.parametrize("solver", ["appsi_highs", "highs"])
def test_pyomo_gives_highs_the_warm_start(highs_starts: list[int], solver: str) -> None:
    _need("pyomo")
    s = solve(_tiny(), "milp", backend="pyomo", solver=solver, formulation="flow", warm_start=True)
    assert highs_starts  # the start reached HiGHS
    assert s.info["warm_start_applied"] is True
    off = solve(_tiny(), "milp", backend="pyomo", solver=solver, formulation="flow",
                warm_start=False)  # fmt: skip
    assert off.info["warm_start_applied"] is False
    assert len(highs_starts) == 1


def test_pyomo_appsi_highs_takes_the_time_limit(highs_options: list[tuple[str, Any]]) -> None:
    _need("pyomo")
    solve(_tiny(), "milp", backend="pyomo", formulation="flow", time_limit=30.0)
    limits = [v for k, v in highs_options if k == "time_limit"]
    assert limits and all(0 < v <= 30.0 for v in limits)


def test_lower_bound_on_pyomo_takes_its_time_limit(highs_options: list[tuple[str, Any]]) -> None:
    _need("pyomo")
    bound = mrta_opt.lower_bound(_tiny(), "lp", backend="pyomo", time_limit=30.0)
    assert bound <= solve(_tiny(), "milp").cost + 1e-9
    assert any(k == "time_limit" and 0 < v <= 30.0 for k, v in highs_options)


def test_pulp_cbc_gets_presolve_threads_and_the_start(monkeypatch: pytest.MonkeyPatch) -> None:
    _need("pulp")
    import pulp

    given: list[dict[str, Any]] = []
    original = pulp.PULP_CBC_CMD

    def recording(**kwargs: Any) -> Any:
        given.append(kwargs)
        return original(**kwargs)

    monkeypatch.setattr(pulp, "PULP_CBC_CMD", recording)
    solve(_tiny(), "milp", backend="pulp", formulation="flow", threads=2, presolve=False,
          warm_start=True)  # fmt: skip
    assert given
    mip = [k for k in given if k.get("warmStart")]
    assert mip and all(k["presolve"] is False and k["threads"] == 2 for k in given)


def test_cvxpy_scip_gets_presolve(monkeypatch: pytest.MonkeyPatch) -> None:
    _need_cvxpy_solver("SCIP")
    import cvxpy as cp

    given: list[dict[str, Any]] = []
    original = cp.Problem.solve

    def recording(self: Any, *args: Any, **kwargs: Any) -> Any:
        given.append(kwargs)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(cp.Problem, "solve", recording)
    s = solve(_tiny(), "milp", backend="cvxpy", solver="SCIP", formulation="flow", presolve=False)
    assert given and all(k["scip_params"]["presolving/maxrounds"] == 0 for k in given)
    assert s.info["presolve"] == "off"


def test_scip_session_gets_presolve() -> None:
    _need("scip")
    model = build_model(_tiny(), "dfj")
    assert open_session(model, "scip", presolve=False).options == {"presolving/maxrounds": 0}
    assert open_session(model, "scip", presolve=True).options == {"presolving/maxrounds": -1}
    s = solve(_tiny(), "milp", backend="scip", presolve=False)
    assert s.info["presolve"] == "off"


DEFAULT_PAIRS = [
    ("highs", None),
    ("pulp", None),
    ("pulp", "HiGHS"),
    ("pyomo", None),
    ("pyomo", "highs"),
    ("cvxpy", None),
    ("cvxpy", "SCIP"),
    ("scip", None),
]


@pytest.mark.parametrize(("backend", "solver"), DEFAULT_PAIRS)
def test_the_default_call_solves_on_every_backend(backend: str, solver: str | None) -> None:
    from mrta_opt.backends.capabilities import SOLVER_OPTIONS

    _need(backend)
    if backend == "cvxpy" and solver is not None:
        _need_cvxpy_solver(solver)
    p = _tiny()
    best = solve(p, "milp", backend="highs").cost
    s = solve(p, "milp", backend=backend, solver=solver)
    assert s.status == "optimal"
    assert math.isclose(s.cost, best, rel_tol=1e-6)
    name = solver or {"highs": "highs", "pulp": "CBC", "pyomo": "appsi_highs",
                      "cvxpy": "HIGHS", "scip": "scip"}[backend]  # fmt: skip
    assert s.info["warm_start_applied"] is SOLVER_OPTIONS[(backend, name)].warm_start
    assert s.info["presolve"] in ("on", "off", "default")


def test_the_measured_presolve_default_stays_on_highs() -> None:
    p = _tiny()
    assert solve(p, "milp", formulation="dfj").info["presolve"] == "off"
    assert solve(p, "milp", formulation="flow").info["presolve"] == "default"
    assert solve(p, "milp", formulation="dfj", presolve=True).info["presolve"] == "on"


def test_the_table_names_every_solver_of_every_backend() -> None:
    from mrta_opt.backends.base import BACKENDS, backend_solvers
    from mrta_opt.backends.capabilities import SOLVER_OPTIONS

    listed = {(b, s) for b in BACKENDS for s in backend_solvers(b)}
    assert listed == set(SOLVER_OPTIONS)


@pytest.mark.parametrize("warm_start", ["auto", False])
def test_the_set_partitioning_fallback_starts_its_mips_only_when_asked(
    highs_starts: list[int], warm_start: Any
) -> None:
    # one column allowed: the routes within the gap pass it, and the cut loop of dfj finishes
    p = worlds.random_problem(4, 12, seed=0)
    s = solve(p, "milp", formulation="sp", max_columns=1, warm_start=warm_start)
    assert s.info["sp"]["fallback"] == "dfj"
    assert bool(highs_starts) is (warm_start == "auto")
    assert s.info["warm_start_applied"] is (warm_start == "auto")
    assert s.status == "optimal"
    assert math.isclose(s.cost, solve(p, "milp", formulation="dfj").cost, rel_tol=1e-9)
