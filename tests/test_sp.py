"""formulation="sp": set partitioning by column generation, cuts and enumeration."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrta_opt import InvalidOptionError, Problem, lower_bound, solve
from mrta_opt.cut_loop import OPTIMALITY_TOL, normalise
from mrta_opt.sp import solve_sp
from mrta_opt.sp.arcs import NgMemory, arc_costs
from mrta_opt.sp.cuts import (
    arc_flows,
    inflow_coefficients,
    separate_capacity_cuts,
    separate_subset_rows,
    subset_row_coefficients,
)
from mrta_opt.sp.enumerate import enumerate_routes
from mrta_opt.sp.master import RouteMaster
from mrta_opt.sp.pricing import (
    best_routes,
    min_reduced_costs,
    ng_levels,
    route_lower_bounds,
)
from mrta_opt.worlds import random_problem, validation_set


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9)


def _routes(n_t: int, length: int):
    """Every elementary route (ordered) of 1 .. length tasks."""
    for k in range(1, length + 1):
        yield from itertools.permutations(range(n_t), k)


def _route_rc(arcs, a: int, r: tuple[int, ...]) -> float:
    v = arcs.start[a, r[0]]
    for i, j in itertools.pairwise(r):
        v += arcs.task[i, j]
    if arcs.sr_bits is not None:  # each subset-row cut the route meets twice
        weights = arcs.penalty(np.left_shift(np.uint64(1), np.arange(64, dtype=np.uint64)))
        bits = [int(arcs.sr_bits[t]) for t in r]
        met = 0
        for b in bits:
            met |= b
        for c in range(met.bit_length()):
            hits = sum((b >> c) & 1 for b in bits)
            v += weights[c] * (hits // 2)
    return float(v)


def _random_duals(p: Problem, rng: np.random.Generator, n_cuts: int = 3, n_sr: int = 4):
    n_a, n_t = p.n_agents, p.n_tasks
    scale = float(p.agent_task_dist.mean())
    pi = rng.uniform(0.0, 1.5 * scale, n_t)
    mu = -rng.uniform(0.0, 0.5 * scale, n_a)
    sets = rng.random((n_cuts, n_t)) < 0.5
    sigma = rng.uniform(0.0, 0.3 * scale, n_cuts)
    triples = np.zeros((n_sr, n_t), dtype=bool)
    for k in range(n_sr):
        triples[k, rng.permutation(n_t)[:3]] = True
    rho = -rng.uniform(0.0, 0.5 * scale, n_sr)
    arcs = arc_costs(p.agent_task_dist, p.task_task_dist, pi, mu, sets, sigma, triples, rho)
    return arcs, sets


# -- pricing ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
def test_pricing_dp_equals_exhaustive_routes(seed):
    """Up to 9 tasks the ng-memory holds every task: the DP is exact elementary pricing."""
    rng = np.random.default_rng(seed)
    n_a, n_t, L = 2 + seed % 2, 6 + seed % 3, 3 + seed % 2
    p = random_problem(n_a, n_t, seed=seed)
    arcs, _ = _random_duals(p, rng)
    ng = NgMemory.build(p.task_task_dist)
    exact = np.array([min(_route_rc(arcs, a, r) for r in _routes(n_t, L)) for a in range(n_a)])
    levels, capped = ng_levels(arcs, ng, L, threshold=math.inf)
    assert not capped
    np.testing.assert_allclose(min_reduced_costs(levels, arcs), exact, rtol=1e-12, atol=1e-9)
    # pruned at 0: the negative minima are exact, the others are known to be >= 0
    pruned, _ = ng_levels(arcs, ng, L, threshold=0.0)
    got = min_reduced_costs(pruned, arcs)
    np.testing.assert_allclose(np.minimum(got, 0), np.minimum(exact, 0), rtol=1e-12, atol=1e-9)
    assert np.all(route_lower_bounds(arcs, L) <= exact + 1e-9)
    for a, r, rc in best_routes(pruned, arcs, tol=1e-9, max_routes=10):
        assert len(set(r)) == len(r) <= L
        assert math.isclose(rc, _route_rc(arcs, a, r), rel_tol=1e-12, abs_tol=1e-9) and rc < 0


def test_pricing_is_a_relaxation_beyond_the_ng_memory():
    """12 tasks, 8 remembered: the ng minimum is at most the elementary one."""
    rng = np.random.default_rng(5)
    p = random_problem(2, 12, seed=5)
    arcs, _ = _random_duals(p, rng)
    ng = NgMemory.build(p.task_task_dist)
    levels, _ = ng_levels(arcs, ng, 3, threshold=math.inf)
    exact = np.array([min(_route_rc(arcs, a, r) for r in _routes(12, 3)) for a in range(2)])
    assert np.all(min_reduced_costs(levels, arcs) <= exact + 1e-9)


def test_ng_memory_forbids_revisits_of_near_tasks():
    p = random_problem(1, 5, seed=1)
    ng = NgMemory.build(p.task_task_dist)
    assert ng.neighbours.shape == (5, 4)
    # a path from i remembers i: prepending i again is never allowed, and j
    # remembers i when i is one of its neighbours
    for i, j in itertools.permutations(range(5), 2):
        m = int(ng.successor[i, j, 0])
        pos = ng.position[j, i]
        assert (m >> pos) & 1 == 1


# -- duals and cuts --------------------------------------------------------------------
def test_folded_duals_match_highs_reduced_costs():
    """The arc costs built from the row duals give HiGHS's own column reduced costs."""
    p = random_problem(3, 10, seed=2, capacity="tight")
    unit, _ = normalise(p)
    L = unit.max_route_length
    master = RouteMaster(unit.n_agents, unit.n_tasks, L, threads=1)
    rng = np.random.default_rng(0)
    cols = []
    for a in range(unit.n_agents):
        for r in _routes(unit.n_tasks, 2):
            cols.append((a, r, unit.route_cost(a, r)))
    for _ in range(60):
        a = int(rng.integers(unit.n_agents))
        r = tuple(int(t) for t in rng.permutation(unit.n_tasks)[:L])
        cols.append((a, r, unit.route_cost(a, r)))
    master.add_columns(cols)
    master.add_cuts([(0, 1, 2, 3, 4, 5), (2, 3, 7, 8, 9)])
    master.add_subset_rows([(0, 1, 2), (3, 4, 5), (1, 6, 8)])
    master.add_cuts([(4, 5, 6, 7, 8)])  # rows of both kinds, interleaved
    lp = master.solve(None)
    assert lp.status == "optimal"
    c = master.cuts
    arcs = arc_costs(
        unit.agent_task_dist, unit.task_task_dist, lp.task_duals, lp.agent_duals,
        c.cap_sets, lp.cut_duals, c.sr_sets, lp.sr_duals,
    )  # fmt: skip
    ours = np.array([_route_rc(arcs, *master.columns.route(k)) for k in range(len(cols))])
    np.testing.assert_allclose(ours, master.reduced_costs(), atol=1e-7)
    assert math.isclose(lp.dual_objective, lp.objective, rel_tol=1e-9)


def test_inflow_coefficients_count_arcs_into_the_set():
    rng = np.random.default_rng(3)
    member = rng.random((5, 9)) < 0.4
    tasks = np.full((30, 4), -1)
    for k in range(30):
        r = rng.permutation(9)[: rng.integers(1, 5)]
        tasks[k, : r.size] = r
    coef = inflow_coefficients(member, tasks)
    for s in range(5):
        for k in range(30):
            r = [t for t in tasks[k] if t >= 0]
            want = int(member[s, r[0]]) + sum(
                1 for i, j in itertools.pairwise(r) if member[s, j] and not member[s, i]
            )
            assert coef[s, k] == want


def test_separation_finds_a_violated_capacity_cut():
    # two half routes 0-1-2 and 2-3 ... a flow of 1.5 inside {0, 1, 2, 3} with L = 2
    Y = np.zeros((4, 4))
    Y[0, 1] = Y[1, 2] = Y[2, 3] = 1.0
    tasks = np.array([[0, 1, 2, 3]])
    assert np.allclose(arc_flows(tasks, np.array([1.0]), 4), Y)
    sets = separate_capacity_cuts(Y, 2)
    assert (0, 1, 2, 3) in sets  # y(S) = 3 > |S| - ceil(4 / 2) = 2
    assert separate_capacity_cuts(Y, 4) == []  # one route may hold all four


def test_subset_row_cuts_separate_the_odd_cycle():
    """Routes {0, 1}, {1, 2}, {0, 2} at 1/2 each: 1.5 on the triple's row."""
    tasks = np.array([[0, 1, -1], [1, 2, -1], [2, 0, -1], [3, 4, 5]])
    values = np.array([0.5, 0.5, 0.5, 1.0])
    member = np.zeros((2, 6), dtype=bool)
    member[0, [0, 1, 2]] = True
    member[1, [3, 4, 5]] = True
    assert subset_row_coefficients(member, tasks).tolist() == [[1, 1, 1, 0], [0, 0, 0, 1]]
    assert separate_subset_rows(tasks, values, 6) == [(0, 1, 2)]
    assert separate_subset_rows(tasks, values, 6, known={(0, 1, 2)}) == []


def test_enumeration_holds_every_route_within_the_gap():
    rng = np.random.default_rng(7)
    p = random_problem(2, 7, seed=7)
    arcs, _ = _random_duals(p, rng)
    L, gap = 3, 5.0
    enum = enumerate_routes(arcs, p.agent_task_dist, p.task_task_dist, L, gap, max_routes=10**6)
    assert enum.complete and len(enum) > 0
    got = {(int(a), frozenset(int(t) for t in T if t >= 0)) for a, T in zip(enum.agent, enum.tasks)}
    for a in range(2):
        best: dict[frozenset, tuple[float, tuple]] = {}
        for r in _routes(7, L):
            c = p.route_cost(a, r)
            key = frozenset(r)
            if key not in best or c < best[key][0]:
                best[key] = (c, r)
        for key, (_, r) in best.items():
            if _route_rc(arcs, a, r) <= gap:  # the cheapest order of a set within the gap
                assert (a, key) in got
    for a, T, rc, c in zip(enum.agent, enum.tasks, enum.reduced_cost, enum.cost):
        r = tuple(int(t) for t in T if t >= 0)
        assert rc <= gap + 1e-9 and math.isclose(rc, _route_rc(arcs, int(a), r), abs_tol=1e-9)
        assert math.isclose(c, p.route_cost(int(a), r), rel_tol=1e-12)
    small = enumerate_routes(arcs, p.agent_task_dist, p.task_task_dist, L, gap, max_routes=5)
    assert len(small) <= 5 and not small.complete and small.gap < gap
    assert np.all(small.reduced_cost <= small.gap)


# -- the solver ------------------------------------------------------------------------
def _tiny_worlds():
    out = []
    for cap in ("tight", "loose", 3):
        for a, t, seed in ((1, 3, 0), (2, 6, 1), (3, 9, 2), (4, 10, 3)):
            out.append(random_problem(a, t, seed=seed, capacity=cap))
    out.append(random_problem(6, 5, seed=6, capacity=1))
    out.append(Problem([[0, 0], [0, 0], [5, 5]], [[1, 1], [2, 2], [4, 5], [6, 6]], capacity=2))
    return out


def test_sp_equals_bruteforce_on_tiny_worlds():
    for p in _tiny_worlds():
        s = solve(p, "milp", formulation="sp")
        best = solve(p, "bruteforce").cost
        assert s.status == "optimal", p
        assert _close(s.cost, best), (p, s.cost, best)
        assert s.bound is not None and s.bound <= s.cost and s.gap <= OPTIMALITY_TOL
        assert s.info["formulation"] == "sp" and s.info["backend"] == "highs"
        assert s.info["sp"]["fallback"] is None


@pytest.mark.parametrize("seed", range(3))
def test_sp_equals_load_and_dfj_on_small_tight_worlds(seed):
    p = random_problem(4 + seed, 12 + 2 * seed, seed=40 + seed, capacity="tight")
    s = solve(p, "milp", formulation="sp", threads=1)
    assert s.status == "optimal"
    for formulation in ("load", "dfj"):
        ref = solve(p, "milp", formulation=formulation, threads=1)
        assert ref.status == "optimal" and _close(s.cost, ref.cost), (formulation, s.cost, ref.cost)


def test_sp_on_a_twenty_agent_tight_world_uses_the_enumeration():
    p = validation_set(20, 13, capacity="tight")[12]  # the root leaves a gap
    s = solve(p, "milp", formulation="sp", threads=1)
    assert s.status == "optimal" and s.gap <= OPTIMALITY_TOL
    sp = s.info["sp"]
    assert sp["columns"] > 0 and sp["cuts"] > 0 and sp["enumerated"] > 0
    assert sp["enumeration_complete"] and sp["fallback"] is None


def test_fallback_to_the_cut_loop_when_the_routes_pass_the_budget():
    p = random_problem(4, 13, seed=11, capacity="tight")  # a world the root does not close
    s = solve(p, "milp", formulation="sp", threads=1, max_columns=2)
    ref = solve(p, "milp", formulation="load", threads=1)
    assert s.status == "optimal" and _close(s.cost, ref.cost)
    assert s.info["sp"]["fallback"] == "load" and not s.info["sp"]["enumeration_complete"]


@st.composite
def _worlds(draw):
    n_a = draw(st.integers(1, 3))
    n_t = draw(st.integers(0, 7))
    grid = st.integers(0, 4)  # a coarse grid: coincident points are common
    agents = [[draw(grid), draw(grid)] for _ in range(n_a)]
    tasks = [[draw(grid), draw(grid)] for _ in range(n_t)]
    low = max(1, -(-n_t // n_a))
    cap = draw(st.none() | st.integers(low, max(low, n_t)))
    return Problem(agents, tasks, capacity=cap)


@settings(max_examples=40, derandomize=True, deadline=None)
@given(p=_worlds())
def test_sp_equals_bruteforce_on_random_and_degenerate_worlds(p):
    s = solve(p, "milp", formulation="sp")
    best = solve(p, "bruteforce").cost
    assert s.status == "optimal"
    assert math.isclose(s.cost, best, rel_tol=1e-6, abs_tol=1e-9)
    assert s.bound is not None and s.bound <= s.cost


def test_degenerate_worlds():
    one = Problem([[0, 0]], [[1, 0], [2, 0], [0, 3]], capacity=3)
    assert _close(solve(one, "milp", formulation="sp").cost, solve(one, "bruteforce").cost)
    same = Problem([[1, 1], [1, 1]], [[1, 1]] * 4, capacity=2)
    s = solve(same, "milp", formulation="sp")
    assert s.cost == 0 and s.status == "optimal"
    unit = random_problem(5, 5, seed=3, capacity=1)
    s = solve(unit, "milp", formulation="sp")
    assert _close(s.cost, solve(unit, "bruteforce").cost) and all(len(r) <= 1 for r in s.routes)
    empty = solve(Problem([[0, 0]], []), "milp", formulation="sp")
    assert empty.cost == 0 and empty.status == "optimal"


def test_time_limit_returns_a_verified_incumbent_and_a_valid_bound():
    p = validation_set(10, 5, capacity="tight")[4]
    opt = solve(p, "milp", formulation="sp", threads=1).cost
    for limit in (0.005, 0.06):
        s = solve(p, "milp", formulation="sp", threads=1, time_limit=limit)
        assert s.status in ("time_limit", "optimal")
        s.verify(p)
        assert s.cost >= opt * (1 - 1e-9)
        assert s.bound is not None and s.bound <= opt * (1 + 1e-9) and s.bound <= s.cost
        if s.status == "time_limit":
            assert s.gap is None or s.gap > 0


def test_mip_gap_stops_early_with_feasible():
    p = random_problem(4, 13, seed=11, capacity="tight")
    s = solve(p, "milp", formulation="sp", mip_gap=0.5)
    assert s.status in ("feasible", "optimal") and s.gap <= 0.5


@pytest.mark.parametrize("f", [1e-6, 1e-3, 1e3, 1e6])
def test_sp_is_unit_free(f):
    p = random_problem(4, 14, seed=21, capacity="tight")
    base = solve(p, "milp", formulation="sp")
    q = Problem(p.agents * f, p.tasks * f, capacity=p.capacity)
    s = solve(q, "milp", formulation="sp")
    assert s.status == base.status == "optimal"
    assert s.routes == base.routes
    assert math.isclose(s.cost, base.cost * f, rel_tol=1e-9)
    assert s.gap <= OPTIMALITY_TOL


def test_options_are_checked():
    p = random_problem(2, 4, seed=0, capacity="tight")
    for opts, name in (
        ({"backend": "pulp"}, "formulation 'sp' runs on HiGHS"),
        ({"backend": "highs", "solver": "cbc"}, "formulation 'sp' runs on HiGHS"),
        ({"max_columns": 0}, "max_columns"),
        ({"max_columns": 2.0}, "max_columns"),
        ({"max_columns": True}, "max_columns"),
        ({"threads": 0}, "threads"),
        ({"time_limit": 0}, "time_limit"),
        ({"mip_gap": 1.0}, "mip_gap"),
        ({"root_cuts": "yes"}, "root_cuts"),
    ):
        with pytest.raises(InvalidOptionError, match=name):
            solve(p, "milp", formulation="sp", **opts)
    with pytest.raises(InvalidOptionError, match="relaxation 'sp'"):
        lower_bound(p, "sp", formulation="dfj")
    s = solve(p, "milp", formulation="sp", max_columns=50, root_cuts=False, presolve=False)
    assert s.status == "optimal"


def test_lower_bound_sp_is_the_root_bound():
    for seed in range(3):
        p = random_problem(3, 9, seed=seed, capacity="tight")
        opt = solve(p, "bruteforce").cost
        lp, root = lower_bound(p, "lp", formulation="sp"), lower_bound(p, "sp")
        assert lp <= root * (1 + 1e-9) and root <= opt * (1 + 1e-9)
        assert lower_bound(p, "lp", formulation="dfj") <= lp * (1 + 1e-9)
        assert math.isclose(lower_bound(p, "lp+cuts", formulation="sp"), root, rel_tol=1e-12)


def test_solve_sp_reports_its_work():
    p = random_problem(5, 18, seed=3, capacity="tight")
    unit, scale = normalise(p)
    res = solve_sp(unit, threads=1)
    assert res.stopped and math.isclose(res.cost * scale, p.total_cost(res.routes), rel_tol=1e-9)
    for key in ("columns", "cuts", "cut_rounds", "pricing_rounds", "enumerated", "fallback"):
        assert key in res.info
