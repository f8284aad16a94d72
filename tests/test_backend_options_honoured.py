"""threads, presolve, warm_start, mip_gap, time_limit: passed to the solver, or refused first.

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
    ({"backend": "cvxpy", "solver": "CBC", "time_limit": 10.0}, "cvxpy", "CBC", "time_limit"),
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


def _open_without_solver(
    monkeypatch: pytest.MonkeyPatch, backend: str, solver: str, **options: Any
) -> Any:
    """A session of a solver not installed here: its option code runs, nothing solves."""
    model = build_model(_tiny(), "flow")
    if backend == "pyomo":
        pyo = pytest.importorskip("pyomo.environ")
        monkeypatch.setattr(type(pyo.SolverFactory(solver)), "available", lambda *a, **k: True)
    else:
        cp = pytest.importorskip("cvxpy")
        monkeypatch.setattr(cp, "installed_solvers", lambda: [solver])
    return open_session(model, backend, solver=solver, **options)


def test_the_defaults_pass_on_every_pair() -> None:
    from mrta_opt.backends.capabilities import SOLVER_OPTIONS, check_solver_options
    from mrta_opt.milp_options import check_milp_options

    for backend, solver in SOLVER_OPTIONS:
        check_solver_options(backend, solver, mip_gap=0.0, time_limit=None, where="session")
        check_milp_options(backend=backend, solver=solver, mip_gap=0.0, time_limit=None)


def test_the_table_says_which_pairs_take_a_gap_and_a_time_limit() -> None:
    from mrta_opt.backends.capabilities import SOLVER_OPTIONS

    assert all(caps.takes("mip_gap") for caps in SOLVER_OPTIONS.values())
    no_limit = {pair for pair, caps in SOLVER_OPTIONS.items() if not caps.takes("time_limit")}
    assert no_limit == {("cvxpy", "CBC")}


def test_a_gap_is_refused_by_name_where_the_table_says_so(
    nothing_built: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dataclasses import replace

    from mrta_opt.backends import capabilities

    pair = ("pyomo", "glpk")
    monkeypatch.setitem(
        capabilities.SOLVER_OPTIONS, pair, replace(capabilities.SOLVER_OPTIONS[pair], mip_gap=False)
    )
    with pytest.raises(InvalidOptionError) as caught:
        solve(_tiny(), "milp", backend="pyomo", solver="glpk", mip_gap=0.01)
    message = str(caught.value)
    assert "backend 'pyomo' with solver 'glpk'" in message
    assert "mip_gap=0.0" in message and "solver='appsi_highs'" in message
    check_request("milp", {"backend": "pyomo", "solver": "glpk", "mip_gap": 0.0})


def test_a_session_refuses_a_time_limit_before_building(monkeypatch: pytest.MonkeyPatch) -> None:
    import mrta_opt.backends.cvxpy_backend as cvxpy_backend

    session = _open_without_solver(monkeypatch, "cvxpy", "CBC")

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the cvxpy problem was built before the option check")

    monkeypatch.setattr(cvxpy_backend, "build_cvxpy", refuse)
    refused = "backend 'cvxpy' with solver 'CBC'.*time_limit="
    for relax in (False, True):
        with pytest.raises(InvalidOptionError, match=refused):
            session.solve(relax=relax, time_limit=5.0)


@pytest.mark.parametrize(
    ("solver", "key"),
    [
        ("glpk", "mipgap"),
        ("scip", "limits/gap"),
        ("gurobi", "MIPGap"),
        ("cplex", "mip_tolerances_mipgap"),
    ],
)
def test_pyomo_shell_solvers_get_the_gap_zero_included(
    monkeypatch: pytest.MonkeyPatch, solver: str, key: str
) -> None:
    from mrta_opt.backends.base import SolveRequest

    session = _open_without_solver(monkeypatch, "pyomo", solver)
    session._options(SolveRequest(mip_gap=0.02), False)
    assert session._opt.options[key] == 0.02
    session._options(SolveRequest(), False)
    assert session._opt.options[key] == 0.0  # the default proves optimality


def test_pyomo_gives_the_time_limit_where_each_plugin_reads_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Pyomo's Gurobi plugins never turn solve(timelimit=) into Gurobi's TimeLimit
    from mrta_opt.backends.base import SolveRequest

    gurobi = _open_without_solver(monkeypatch, "pyomo", "gurobi")
    kwargs = gurobi._options(SolveRequest(time_limit=6.5), False)
    assert gurobi._opt.options["TimeLimit"] == 6.5
    assert "timelimit" not in kwargs
    gurobi._options(SolveRequest(), False)
    assert "TimeLimit" not in gurobi._opt.options  # no limit left from the last solve
    for solver in ("cbc", "glpk", "scip", "cplex"):  # -sec, --tmlim, limits/time, set timelimit
        session = _open_without_solver(monkeypatch, "pyomo", solver)
        assert session._options(SolveRequest(time_limit=6.5), False)["timelimit"] == 7
        assert "timelimit" not in session._options(SolveRequest(), False)
        assert "TimeLimit" not in session._opt.options


def test_cvxpy_glpk_mi_gets_the_gap_and_the_time_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    from mrta_opt.backends.base import SolveRequest
    from mrta_opt.backends.cvxpy_backend import GLPK_MAX_TM_LIM

    session = _open_without_solver(monkeypatch, "cvxpy", "GLPK_MI")
    opts = session._options(SolveRequest(mip_gap=0.02, time_limit=1.5))
    assert opts == {"mip_gap": 0.02, "tm_lim": 1500}
    assert type(opts["mip_gap"]) is float and type(opts["tm_lim"]) is int  # as cvxopt reads them
    assert session._options(SolveRequest()) == {"mip_gap": 0.0}
    assert session._options(SolveRequest(relax=True, time_limit=2.0)) == {"tm_lim": 2000}
    assert session._options(SolveRequest(time_limit=1e9))["tm_lim"] == GLPK_MAX_TM_LIM


def test_cvxpy_cbc_gets_the_relative_gap(monkeypatch: pytest.MonkeyPatch) -> None:
    from mrta_opt.backends.base import SolveRequest

    session = _open_without_solver(monkeypatch, "cvxpy", "CBC")
    assert session._options(SolveRequest(mip_gap=0.02)) == {"allowableFractionGap": 0.02}
    assert session._options(SolveRequest()) == {"allowableFractionGap": 0.0}
    assert session._options(SolveRequest(relax=True)) == {}


def test_every_backend_has_one_default_solver_of_its_own_list() -> None:
    from mrta_opt.backends.base import BACKENDS
    from mrta_opt.backends.capabilities import DEFAULT_SOLVERS, SOLVER_OPTIONS

    assert set(DEFAULT_SOLVERS) == set(BACKENDS)
    assert all((b, s) in SOLVER_OPTIONS for b, s in DEFAULT_SOLVERS.items())
