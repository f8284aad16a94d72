"""Phase 3 group moves: cycles and chains among three agents, neighbourhood search, budget."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_trading import _valid

import mrta_opt
from mrta_opt import worlds
from mrta_opt.consensus import CbbaEngine
from mrta_opt.consensus.trading.chains import (
    apply_group,
    coordinator_table,
    group_moves,
    raw_group_moves,
    route_block,
)
from mrta_opt.consensus.trading.moves import best_pair_moves, node_distances
from mrta_opt.consensus.trading.reorder import route_cost
from mrta_opt.consensus.trading.search import neighbourhood_search
from mrta_opt.errors import InvalidOptionError

TOL = 1e-7


def _complete(n):
    return [[k for k in range(n) if k != i] for i in range(n)]


def _best_insert(problem, agent, route, t):
    return min(
        route_cost(problem, agent, (*route[:i], t, *route[i:])) for i in range(len(route) + 1)
    )


def _best_group_gain(problem, routes):
    """Largest raw gain of a cycle or chain, by enumeration of every triple and task."""
    cost = {a: route_cost(problem, a, r) for a, r in routes.items()}
    best = -np.inf
    for a, b, c in itertools.permutations(routes, 3):
        for x in routes[a]:
            ra = tuple(t for t in routes[a] if t != x)
            for y in routes[b]:
                rb = tuple(t for t in routes[b] if t != y)
                in_b = _best_insert(problem, b, rb, x)
                if len(routes[c]) < problem.max_route_length:  # chain a -> b -> c
                    g = cost[a] - route_cost(problem, a, ra) + cost[b] - in_b
                    best = max(best, g + cost[c] - _best_insert(problem, c, routes[c], y))
                for z in routes[c]:  # cycle a -> b -> c -> a
                    rc = tuple(t for t in routes[c] if t != z)
                    g = cost[a] + cost[b] + cost[c] - in_b
                    g -= _best_insert(problem, a, ra, z) + _best_insert(problem, c, rc, y)
                    best = max(best, g)
    return best


def _setup(p, routes):
    dn = node_distances(p)
    view = {a: tuple(r) for a, r in enumerate(routes)}
    blocks = {a: route_block(p, dn, a, r) for a, r in view.items()}
    return view, blocks, coordinator_table(_complete(p.n_agents))


SMALL = [(4, 9, "tight"), (4, 10, 3), (5, 11, "tight"), (3, 7, 3)]


@pytest.mark.parametrize("n_a,n_t,cap", SMALL)
def test_group_moves_realise_their_gain_and_the_best_is_found(n_a, n_t, cap):
    """Every raw cycle and chain realises exactly its gain; the best one is the enumerated best."""
    kinds = set()
    for seed in range(12):
        p = worlds.random_problem(n_a, n_t, seed=seed, capacity=cap)
        routes = mrta_opt.solve(p, "cbba", improve="none").routes
        view, blocks, coord = _setup(p, routes)
        raws = raw_group_moves(p, view, blocks, coord, list(range(n_a)), 1e-9)
        longer = raw_group_moves(p, view, blocks, coord, list(range(n_a)), 1e-9, n_a)
        for mv in longer:
            if mv.kind == "chain" and len(mv.tasks) > 2:
                assert len(set(mv.owners)) == len(mv.tasks) + 1
                kinds.add("long chain")
        for mv in raws + longer:
            old = {m: view[m] for m in set(mv.owners)}
            new = apply_group(p, old, mv.kind, mv.tasks, mv.owners)
            _valid(p, [new.get(a, view[a]) for a in range(n_a)])
            real = sum(route_cost(p, m, old[m]) - route_cost(p, m, new[m]) for m in old)
            assert real == pytest.approx(mv.gain, abs=TOL)
            kinds.add(mv.kind)
        best = _best_group_gain(p, view)
        top = max((mv.gain for mv in raws), default=-np.inf)
        if best > 1e-9:
            assert top == pytest.approx(best, abs=TOL)
        else:
            assert not raws
        # scored on re-ordered routes: the gain is exactly the members' decrease
        for c, mv in group_moves(p, view, blocks, coord, list(range(n_a)), 1e-9, {}).items():
            assert mv.coordinator == c == min(mv.members)
            real = sum(
                route_cost(p, m, o) - route_cost(p, m, n)
                for m, o, n in zip(mv.members, mv.old, mv.new)
            )
            assert real == pytest.approx(mv.gain, abs=TOL) and mv.gain > 0
            _valid(p, [dict(zip(mv.members, mv.new)).get(a, view[a]) for a in range(n_a)])
    if (n_a, cap) == (5, "tight"):
        assert kinds == {"cycle", "chain", "long chain"}


def test_coordinator_is_the_lowest_member_linked_to_both_others():
    line = [[1], [0, 2], [1, 3], [2]]
    t = coordinator_table(line)
    assert t[0, 1, 2] == t[2, 1, 0] == 1  # only 1 is linked to both
    assert t[0, 1, 3] == -1 and t[1, 1, 2] == -1
    assert (coordinator_table(_complete(5))[1, 3, 4] == 1) and coordinator_table(_complete(5))[
        4, 2, 3
    ] == 2


def test_trade_with_chains_ends_where_no_pair_or_group_move_improves():
    for seed in range(6):
        p = worlds.random_problem(4, 10, seed=seed, capacity="tight")
        s = mrta_opt.solve(p, "cbba")
        assert s.info["improve_status"] == "local_optimum"
        view, blocks, coord = _setup(p, s.routes)
        assert _best_group_gain(p, view) <= 1e-6
        assert not raw_group_moves(p, view, blocks, coord, list(range(4)), 1e-6)
        for a, b in itertools.combinations(range(4), 2):
            g = best_pair_moves(p, np.array([a]), np.array([b]), [s.routes[a]], [s.routes[b]])[0]
            assert g[0] <= 1e-6


def test_chains_lower_the_cost_on_tight_worlds():
    better = 0
    for seed in range(8):
        p = worlds.random_problem(8, 30, seed=seed, capacity="tight")
        pair = mrta_opt.solve(p, "cbba", improve_options={"chains": False})
        both = mrta_opt.solve(p, "cbba")
        better += both.cost < pair.cost - 1e-9
        _valid(p, both.routes)
    assert better >= 2


def test_neighbourhood_search_returns_a_shorter_valid_allocation():
    found = 0
    for seed in range(10):
        p = worlds.random_problem(6, 18, seed=seed, capacity="tight")
        routes = mrta_opt.solve(p, "cbba", improve="none").routes
        view = {a: tuple(r) for a, r in enumerate(routes)}
        for c in range(6):
            mv = neighbourhood_search(p, c, view, np.random.default_rng(seed), 1e-9, {}, 20)
            if mv is None:
                continue
            found += 1
            new = dict(zip(mv.members, mv.new))
            _valid(p, [new.get(a, view[a]) for a in range(6)])
            real = sum(
                route_cost(p, m, o) - route_cost(p, m, n)
                for m, o, n in zip(mv.members, mv.old, mv.new)
            )
            assert real == pytest.approx(mv.gain, abs=TOL) and mv.gain > 0
    assert found > 0


def _run(p, improve="search", graph="complete", drop_prob=0.0, seed=0, **kw):
    e = CbbaEngine(graph=graph, drop_prob=drop_prob, seed=seed, improve=improve, **kw)
    e.reset(p)
    steps = []
    while not e.done and e.round < 400:
        steps.append(e.step())
    return e, steps


@pytest.mark.parametrize("graph", ["complete", "ring", "line"])
def test_every_round_is_valid_and_never_costlier(graph):
    for seed in range(4):
        p = worlds.random_problem(6, 16, seed=seed, capacity="tight")
        e, steps = _run(p, graph=graph)
        assert e.done and e.improver.status == "local_optimum"
        last = e.improver.initial_cost
        for s in steps:
            if s.phase == "improve":
                _valid(p, s.routes)
                assert s.cost <= last + 1e-9
                last = s.cost
                who = [a for t in s.trades for a in t.members]
                assert len(who) == len(set(who))  # one move per agent and round


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    drop=st.floats(0.01, 0.89),
    improve=st.sampled_from(["trade", "search"]),
    graph=st.sampled_from(["complete", "ring"]),
)
def test_lossy_links_never_lose_a_task_nor_raise_the_cost(seed, drop, improve, graph):
    p = worlds.random_problem(5, 13, seed=seed % 50, capacity="tight")
    e = CbbaEngine(
        graph=graph, drop_prob=drop, seed=seed, improve=improve, improve_rounds=60,
        improve_options={"attempts": 10} if improve == "search" else None,
    )  # fmt: skip
    e.reset(p)
    while not e.converged and e.round < 200:
        e.step()
    e.start_improvement()
    consensus = e.improver.initial_cost
    last = consensus
    while not e.done:
        s = e.step()
        _valid(p, s.routes)
        assert s.cost <= last + 1e-9 and s.cost <= consensus + 1e-9
        last = s.cost
    r = e.result()
    _valid(p, r.routes)
    assert p.total_cost(r.routes) <= consensus + 1e-9


def test_same_seed_same_run():
    p = worlds.random_problem(8, 24, seed=3, capacity="tight")
    for kw in ({}, {"drop_prob": 0.3, "graph": "ring"}):
        a = mrta_opt.solve(p, "cbba", improve="search", seed=7, **kw)
        b = mrta_opt.solve(p, "cbba", improve="search", seed=7, **kw)
        assert a.routes == b.routes and a.messages == b.messages
        assert a.info["trades"] == b.info["trades"]


def test_search_lowers_the_cost_of_trade():
    trade = search = 0.0
    for seed in range(5):
        p = worlds.random_problem(8, 26, seed=seed, capacity="tight")
        trade += mrta_opt.solve(p, "cbba", improve="trade").cost
        search += mrta_opt.solve(p, "cbba", improve="search").cost
    assert search < trade


@pytest.mark.parametrize("budget", [0, 7, 40])
def test_message_budget_caps_phase_three(budget):
    for seed in range(4):
        p = worlds.random_problem(6, 18, seed=seed, capacity="tight")
        for drop in (0.0, 0.3):
            s = mrta_opt.solve(
                p, "cbba", improve="search", improve_messages=budget, drop_prob=drop, seed=seed
            )
            _valid(p, s.routes)
            assert s.info["improve_messages"] <= budget
            if s.info["improve_status"] == "message_cap":
                assert s.status == "not_converged"
    big = mrta_opt.solve(p, "cbba", improve="search", improve_messages=10**9)
    assert big.routes == mrta_opt.solve(p, "cbba", improve="search").routes


def test_bad_improve_options_are_refused_by_name():
    p = worlds.random_problem(3, 6, seed=0)
    with pytest.raises(InvalidOptionError, match="improve_options"):
        mrta_opt.solve(p, "cbba", improve_options={"chain": True})
    with pytest.raises(InvalidOptionError, match="attempts"):
        mrta_opt.solve(p, "cbba", improve="search", improve_options={"attempts": 0})
    with pytest.raises(InvalidOptionError, match="improve_messages"):
        mrta_opt.solve(p, "cbba", improve_messages=-1)
