"""Phase 3: route re-ordering and neighbour trades after consensus."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import mrta_opt
from mrta_opt import worlds
from mrta_opt.consensus import CbbaEngine, StepResult, TradeStepResult, step_many, trading
from mrta_opt.consensus.trading import (
    MOVE_KINDS,
    apply_move,
    best_pair_moves,
    candidate_moves,
    held_karp,
    reorder_route,
)
from mrta_opt.consensus.trading.chains import GROUP_KINDS
from mrta_opt.errors import InvalidOptionError

TOL = 1e-7


def _valid(problem, routes):
    flat = [t for r in routes for t in r]
    assert sorted(flat) == list(range(problem.n_tasks)), "a task is lost or duplicated"
    assert all(len(r) <= problem.max_route_length for r in routes)


def _best_pair_gain(problem, a, b, ra, rb):
    """Largest decrease of the pair's distance over the move set, by enumeration.

    Relocation of segments of 1-3 tasks (either way round) to any position of
    the other route, swap in place, SWAP* (each task to any position of the
    other route without its partner), 2-opt* (tails, each received tail
    forward or reversed), cross-exchange of segments of 1-2 tasks
    (orientation kept).
    """
    L = problem.max_route_length
    ra, rb = tuple(ra), tuple(rb)
    base = problem.route_cost(a, ra) + problem.route_cost(b, rb)
    outs = []
    for src, dst, rs, rd in ((a, b, ra, rb), (b, a, rb, ra)):
        for seg in (1, 2, 3):
            if len(rd) + seg > L:
                continue
            for q in range(len(rs) - seg + 1):
                left = rs[:q] + rs[q + seg :]
                for piece in {rs[q : q + seg], rs[q : q + seg][::-1]}:
                    for p in range(len(rd) + 1):
                        new = (*rd[:p], *piece, *rd[p:])
                        outs.append(problem.route_cost(src, left) + problem.route_cost(dst, new))
    for q, p in itertools.product(range(len(ra)), range(len(rb))):
        na, nb = list(ra), list(rb)
        na[q], nb[p] = rb[p], ra[q]
        outs.append(problem.route_cost(a, na) + problem.route_cost(b, nb))
        sa, sb = ra[:q] + ra[q + 1 :], rb[:p] + rb[p + 1 :]  # SWAP*
        best_a = min(problem.route_cost(a, (*sa[:i], rb[p], *sa[i:])) for i in range(len(sa) + 1))
        best_b = min(problem.route_cost(b, (*sb[:i], ra[q], *sb[i:])) for i in range(len(sb) + 1))
        outs.append(best_a + best_b)
    for i, j in itertools.product(range(len(ra) + 1), range(len(rb) + 1)):
        na, nb = ra[:i] + rb[j:], rb[:j] + ra[i:]
        if (i, j) != (len(ra), len(rb)) and len(na) <= L and len(nb) <= L:
            outs.append(problem.route_cost(a, na) + problem.route_cost(b, nb))
            for ta, tb in (
                (rb[j:][::-1], ra[i:][::-1]),
                (rb[j:][::-1], ra[i:]),
                (rb[j:], ra[i:][::-1]),
            ):
                na, nb = ra[:i] + ta, rb[:j] + tb  # tails, reversed
                outs.append(problem.route_cost(a, na) + problem.route_cost(b, nb))
    for la, lb in ((1, 2), (2, 1), (2, 2)):  # cross-exchange
        if len(ra) - la + lb > L or len(rb) - lb + la > L:
            continue
        for i, j in itertools.product(range(len(ra) - la + 1), range(len(rb) - lb + 1)):
            na = ra[:i] + rb[j : j + lb] + ra[i + la :]
            nb = rb[:j] + ra[i : i + la] + rb[j + lb :]
            outs.append(problem.route_cost(a, na) + problem.route_cost(b, nb))
    return base - min(outs, default=base)


def _optimal_order_cost(problem, agent, route):
    return min(problem.route_cost(agent, perm) for perm in itertools.permutations(route))


def _best_reordered_gain(problem, a, b, ra, rb, scale):
    """Largest gain of the re-ordered candidates (what trading claims at the end).

    The candidates are the moves of the ``REORDER_POOL`` largest raw gains
    down to the floor, the first ``REORDER_CANDIDATES`` distinct task sets;
    each is scored with both new routes in their best order (Held-Karp, itself
    checked against enumeration) where they are at most ``REORDER_MAX_LEN``.
    """
    floor = -trading.REORDER_FLOOR * scale
    cands = candidate_moves(
        problem, np.array([a]), np.array([b]), [tuple(ra)], [tuple(rb)], trading.REORDER_POOL,
        floor=floor,
    )[0]  # fmt: skip
    base = problem.route_cost(a, ra) + problem.route_cost(b, rb)
    seen, best = set(), -np.inf
    for mv in cands:
        na, nb = apply_move(ra, rb, *mv[1:])
        if (frozenset(na), frozenset(nb)) in seen:
            continue
        seen.add((frozenset(na), frozenset(nb)))
        if max(len(na), len(nb)) <= trading.REORDER_MAX_LEN:
            new = sum(
                held_karp(problem.agent_task_dist[g, list(r)],
                          problem.task_task_dist[np.ix_(r, r)])[0] if r else 0.0
                for g, r in ((a, na), (b, nb))
            )  # fmt: skip
            best = max(best, base - new)
        else:
            best = max(best, mv[0])
        if len(seen) >= trading.REORDER_CANDIDATES:
            break
    return best


def _run(problem, graph="complete", drop_prob=0.0, seed=0, improve="trade", **kw):
    engine = CbbaEngine(graph=graph, drop_prob=drop_prob, seed=seed, improve=improve, **kw)
    engine.reset(problem)
    steps = []
    while not engine.done and engine.round < 300:
        steps.append(engine.step())
    return engine, steps


WORLDS = [(4, 9, "tight"), (5, 12, "tight"), (6, 14, 3), (3, 8, "loose"), (5, 10, 3)]


# -- the pieces ---------------------------------------------------------------------
def test_held_karp_is_exact():
    rng = np.random.default_rng(1)
    for n in range(0, 8):
        pts = rng.random((n + 1, 2))
        d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
        cost, order = held_karp(d[0, 1:], d[1:, 1:])
        assert sorted(order) == list(range(n))
        path = [0, *(o + 1 for o in order)]
        assert cost == pytest.approx(sum(d[path[i], path[i + 1]] for i in range(n)))
        best = min(
            (sum(d[q[i], q[i + 1]] for i in range(n)) for q in map(lambda p: (0, *p),
             itertools.permutations(range(1, n + 1)))),
            default=0.0,
        )  # fmt: skip
        assert cost == pytest.approx(best)


def test_reorder_never_lengthens_and_long_routes_use_local_search():
    p = worlds.random_problem(1, 14, seed=3, capacity="loose")
    route = list(range(14))
    new = reorder_route(p, 0, route)
    assert sorted(new) == route
    assert p.route_cost(0, new) <= p.route_cost(0, route)
    # 2-opt local optimum: no segment reversal shortens it
    for i, k in itertools.combinations(range(14), 2):
        cand = new[:i] + new[i : k + 1][::-1] + new[k + 1 :]
        assert p.route_cost(0, cand) >= p.route_cost(0, new) - TOL
    assert reorder_route(p, 0, new) == new  # stable at its optimum


@pytest.mark.parametrize("capacity", ["loose", "tight", 4])
def test_pair_moves_match_enumeration(capacity):
    rng = np.random.default_rng(7)
    for seed in range(60):
        p = worlds.random_problem(2, int(rng.integers(2, 9)), seed=seed, capacity=capacity)
        L = p.max_route_length
        tasks = [int(t) for t in rng.permutation(p.n_tasks)]
        cut = int(rng.integers(max(0, p.n_tasks - L), min(L, p.n_tasks) + 1))
        ra, rb = tuple(tasks[:cut]), tuple(tasks[cut:])
        gain, *_ = best_pair_moves(p, np.array([0]), np.array([1]), [ra], [rb])
        want = _best_pair_gain(p, 0, 1, ra, rb)
        if np.isfinite(gain[0]):
            assert gain[0] == pytest.approx(want, abs=1e-9)
        else:
            assert want == 0.0


def test_apply_move_realises_the_gain_of_every_kind():
    """The move returned is the one whose gain is reported, for every kind."""
    rng = np.random.default_rng(11)
    seen = set()
    for seed in range(300):
        cap = ("loose", "tight", 4, 5)[seed % 4]
        n_t = int(rng.integers(2, 12 if cap in ("loose", "tight") else 2 * cap + 1))
        p = worlds.random_problem(2, n_t, seed=seed, capacity=cap)
        L = p.max_route_length
        tasks = [int(t) for t in rng.permutation(p.n_tasks)]
        cut = int(rng.integers(max(0, p.n_tasks - L), min(L, p.n_tasks) + 1))
        ra, rb = tuple(tasks[:cut]), tuple(tasks[cut:])
        gain, *move = best_pair_moves(p, np.array([0]), np.array([1]), [ra], [rb])
        if not np.isfinite(gain[0]):
            continue
        kind = int(move[0][0])
        seen.add(MOVE_KINDS[kind])
        na, nb = apply_move(ra, rb, *(int(c[0]) for c in move))
        _valid(p, [na, nb])
        before = p.route_cost(0, ra) + p.route_cost(1, rb)
        assert before - p.route_cost(0, na) - p.route_cost(1, nb) == pytest.approx(
            gain[0], abs=1e-9
        ), MOVE_KINDS[kind]
    assert seen >= {"relocate", "tails", "swap*", "segment", "cross"}, seen


def test_pair_moves_do_not_depend_on_the_batch():
    """Both sides of a pair evaluate it in different batches: results must be bit-identical."""
    p = worlds.random_problem(8, 40, seed=5, capacity="loose")
    rng = np.random.default_rng(3)
    owner = rng.integers(0, 8, size=40)
    routes = [tuple(int(t) for t in np.nonzero(owner == a)[0]) for a in range(8)]
    routes[2] = routes[2] + routes[3]  # one long route: a wider group
    routes[3] = ()
    pairs = list(itertools.combinations(range(8), 2))
    lo, hi = np.array(pairs).T
    every = best_pair_moves(p, lo, hi, [routes[a] for a in lo], [routes[b] for b in hi])
    for e, (a, b) in enumerate(pairs):
        one = best_pair_moves(p, np.array([a]), np.array([b]), [routes[a]], [routes[b]])
        assert [c[0] for c in one] == [c[e] for c in every]
    # the candidates scored on re-ordered routes likewise, the first being the best
    cands = candidate_moves(p, lo, hi, [routes[a] for a in lo], [routes[b] for b in hi], 12)
    for e, (a, b) in enumerate(pairs):
        one = candidate_moves(p, np.array([a]), np.array([b]), [routes[a]], [routes[b]], 12)[0]
        assert one == cands[e]
        if one:
            assert one[0] == (every[0][e], *(int(c[e]) for c in every[1:]))
            assert all(x[0] >= y[0] for x, y in itertools.pairwise(one))


@pytest.mark.parametrize("improve", ["route", "trade"])
def test_zero_tasks_and_one_agent(improve):
    for p in (mrta_opt.Problem([[0, 0], [1, 1]], np.zeros((0, 2))),
              mrta_opt.Problem([[0, 0]], [[1, 1], [2, 0], [0, 3]])):  # fmt: skip
        s = mrta_opt.solve(p, "cbba", improve=improve, graph="ring" if p.n_agents > 2 else None)
        assert s.info["improve_status"] == "local_optimum"
        _valid(p, s.routes)


def test_options_are_checked():
    p = worlds.random_problem(3, 5, seed=0)
    with pytest.raises(InvalidOptionError, match="improve"):
        mrta_opt.solve(p, "cbba", improve="2opt")
    with pytest.raises(InvalidOptionError, match="improve_rounds"):
        mrta_opt.solve(p, "cbba", improve="trade", improve_rounds=0)


# -- what every Phase-3 round guarantees ----------------------------------------------------
@pytest.mark.parametrize("graph", ["complete", "ring", "line", "geometric"])
def test_none_gives_exactly_the_consensus_routes(graph):
    for seed in range(6):
        p = worlds.random_problem(5, 12, seed=seed, capacity="tight")
        ref = CbbaEngine(graph=graph).reset(p).run()
        got = mrta_opt.solve(p, "cbba", graph=graph, improve="none")
        assert got.routes == ref.routes
        assert (got.iterations, got.messages) == (ref.iterations, ref.messages)
        trade = mrta_opt.solve(p, "cbba", graph=graph, improve="trade")
        assert trade.info["cost_before_improve"] == pytest.approx(p.total_cost(ref.routes))
        assert trade.info["consensus_rounds"] == ref.iterations
        assert trade.info["consensus_messages"] == ref.messages


@pytest.mark.parametrize("graph", ["complete", "ring", "geometric"])
@pytest.mark.parametrize("drop_prob", [0.0, 0.2])
def test_every_round_is_valid_and_cost_never_increases(graph, drop_prob):
    for k, (n_a, n_t, cap) in enumerate(WORLDS):
        p = worlds.random_problem(n_a, n_t, seed=10 + k, capacity=cap)
        engine, steps = _run(p, graph, drop_prob, seed=k)
        phase3 = [s for s in steps if s.phase == "improve"]
        assert phase3 and phase3[-1].status == "local_optimum"
        imp = engine.improver
        costs = [imp.initial_cost] + [s.cost for s in phase3]
        assert all(b <= a + 1e-9 for a, b in itertools.pairwise(costs))
        for s, before in zip(phase3, costs):
            _valid(p, s.routes)  # every task on exactly one route, each within L_t
            assert s.cost == pytest.approx(p.total_cost(s.routes))
            assert s.cost_change == pytest.approx(s.cost - before, abs=1e-9)
        _valid(p, engine.result().routes)
        assert engine.result().info["improve_status"] == "local_optimum"


@pytest.mark.parametrize("graph", ["complete", "ring", "line"])
@pytest.mark.parametrize("drop_prob", [0.0, 0.25])
def test_termination_is_a_local_optimum_of_the_move_set(graph, drop_prob):
    for k, (n_a, n_t, cap) in enumerate(WORLDS):
        p = worlds.random_problem(n_a, n_t, seed=30 + k, capacity=cap)
        engine, _ = _run(p, graph, drop_prob, seed=k)
        res = engine.result()
        assert res.status == "feasible" and res.info["improve_status"] == "local_optimum"
        routes = res.routes
        adj = engine.graph.adjacency
        for a, b in zip(*np.nonzero(np.triu(adj))):
            assert _best_pair_gain(p, a, b, routes[a], routes[b]) <= TOL, (a, b)
            gain = _best_reordered_gain(p, a, b, routes[a], routes[b], engine.scale)
            assert gain <= TOL, (a, b)
        for a, r in enumerate(routes):  # every route in its best order
            assert p.route_cost(a, r) <= _optimal_order_cost(p, a, r) + TOL
        imp = engine.improver
        assert all(d is None for d in imp.doubt) and not any(imp.owe)
        for i in range(n_a):  # every cache is current
            for j, (_, r) in imp.cache[i].items():
                assert r == tuple(imp.routes[j])


def test_message_loss_never_loses_or_duplicates_a_task():
    lost = 0
    for seed in range(12):
        p = worlds.random_problem(6, 15, seed=seed, capacity="tight")
        engine = CbbaEngine(graph="ring", drop_prob=0.3, seed=seed, improve="trade")
        engine.reset(p)
        engine.start_improvement()
        while not engine.done:
            engine.step()
            _valid(p, engine.result().routes)  # after every round
        imp = engine.improver
        lost += imp.messages - imp.delivered
        res = engine.result()
        assert res.messages == res.info["consensus_messages"] + res.info["improve_messages"]
        assert p.total_cost(res.routes) <= imp.initial_cost + 1e-9
    assert lost > 0  # losses did happen


def test_each_round_valid_under_heavy_loss_step_by_step():
    p = worlds.random_problem(6, 15, seed=4, capacity="tight")
    engine = CbbaEngine(graph="complete", drop_prob=0.3, seed=2, improve="trade")
    engine.reset(p)
    engine.run(max_iterations=40)
    for s in engine.history:
        if s.phase == "improve":
            _valid(p, s.routes)
    in_doubt = 0
    for seed in range(10):  # a proposer in doubt is resolved later, the allocation stays valid
        e = CbbaEngine(graph="ring", drop_prob=0.3, seed=seed, improve="trade")
        e.reset(worlds.random_problem(6, 15, seed=seed, capacity="tight"))
        e.start_improvement()
        while not e.done:
            e.step()
            in_doubt += any(d is not None for d in e.improver.doubt)
            _valid(e.problem, e.improver.routes)
    assert in_doubt > 0


def test_on_a_line_only_neighbours_trade():
    n = 0
    for seed in range(10):
        p = worlds.random_problem(6, 14, seed=seed, capacity="tight")
        engine, _ = _run(p, "line", 0.0)
        for t in engine.improver.trades:
            # a pair trades along an edge; a group's coordinator is linked to every member
            assert all(abs(m - t.proposer) <= 1 for m in t.members)
            assert t.kind in GROUP_KINDS or abs(t.proposer - t.acceptor) == 1
            n += 1
    assert n > 0


def test_each_agent_trades_at_most_once_per_round():
    for seed in range(8):
        p = worlds.random_problem(10, 30, seed=seed, capacity="tight")
        _, steps = _run(p, "complete")
        for s in steps:
            if s.phase != "improve":
                continue  # consensus rounds make no trades
            who = [a for t in s.trades for a in t.members]
            assert len(who) == len(set(who))


def test_route_mode_reorders_without_messages():
    for seed in range(6):
        p = worlds.random_problem(4, 12, seed=seed, capacity=6)
        base = mrta_opt.solve(p, "cbba", improve="none")
        s = mrta_opt.solve(p, "cbba", improve="route")
        assert s.messages == base.messages and s.iterations == base.iterations + 1
        assert s.info["improve_status"] == "local_optimum" and s.info["trades"] == 0
        assert [sorted(r) for r in s.routes] == [sorted(r) for r in base.routes]
        assert s.cost <= base.cost + 1e-12
        for a, r in enumerate(s.routes):
            assert p.route_cost(a, r) == pytest.approx(_optimal_order_cost(p, a, r))


def test_accounting_rounds_messages_and_status():
    p = worlds.random_problem(8, 24, seed=6, capacity="tight")
    s = mrta_opt.solve(p, "cbba", improve="trade", graph="ring")
    assert s.iterations == s.info["consensus_rounds"] + s.info["improve_rounds"]
    assert s.messages == s.info["consensus_messages"] + s.info["improve_messages"]
    assert s.info["trades"] > 0 and s.status == "feasible"
    capped = mrta_opt.solve(p, "cbba", improve="trade", graph="ring", improve_rounds=1)
    assert capped.info["improve_status"] == "round_cap" and capped.status == "not_converged"
    assert capped.cost <= capped.info["cost_before_improve"] + 1e-9
    assert s.cost <= capped.cost + 1e-9


def test_capped_consensus_then_trading_is_valid():
    p = worlds.random_problem(6, 18, seed=2, capacity="tight")
    s = mrta_opt.solve(p, "cbba", bidder="marginal", max_iterations=2, improve="trade")
    assert s.info["converged"] is False and s.status == "not_converged"
    assert s.info["improve_status"] == "local_optimum"
    assert s.cost <= s.info["cost_before_improve"] + 1e-9


@pytest.mark.parametrize("bidder", ["warped", "path_time", "time_discounted"])
def test_works_with_every_classic_bidder(bidder):
    p = worlds.random_problem(5, 15, seed=1, capacity="tight")
    a = mrta_opt.solve(p, "cbba", bidder=bidder, improve="none")
    b = mrta_opt.solve(p, "cbba", bidder=bidder, improve="trade")
    assert b.cost <= a.cost + 1e-9


def test_phase_three_steps_report_trading_rounds():
    """A Phase-3 step is a TradeStepResult whose fields add up to the run's accounting."""
    p = worlds.random_problem(6, 18, seed=3, capacity="tight")
    engine, steps = _run(p, "ring", 0.2, seed=1)
    phase3 = [s for s in steps if s.phase == "improve"]
    assert all(isinstance(s, TradeStepResult) for s in phase3)
    assert all(isinstance(s, StepResult) for s in steps if s.phase == "consensus")
    assert not hasattr(phase3[0], "picks") and not hasattr(phase3[0], "n_conflicts")
    info = engine.result().info
    assert [s.improve_round for s in phase3] == list(range(1, len(phase3) + 1))
    assert [s.round - s.improve_round for s in phase3] == [info["consensus_rounds"]] * len(phase3)
    assert sum(len(s.trades) for s in phase3) == info["trades"]
    assert sum(s.messages for s in phase3) == info["improve_messages"]
    assert sum(s.delivered for s in phase3) == info["improve_delivered"]
    assert sum(s.cost_change for s in phase3) == pytest.approx(
        p.total_cost(engine.result().routes) - info["cost_before_improve"], abs=1e-9
    )
    assert all(s.status == "trading" and not s.done for s in phase3[:-1])
    assert phase3[-1].status == info["improve_status"] == "local_optimum" and phase3[-1].done
    assert phase3[-1].routes == engine.result().routes
    capped = CbbaEngine(graph="ring", improve="trade", improve_rounds=1).reset(p)
    capped.start_improvement()
    assert capped.step().status == "round_cap"


def test_step_requests_and_step_many_in_phase_three():
    probs = [worlds.random_problem(4, 10, seed=s, capacity="tight") for s in range(3)]
    engines = [CbbaEngine(improve="trade").reset(p) for p in probs]
    for e in engines:
        while not e.converged:
            e.step()
    gen = engines[0].step_requests()
    with pytest.raises(StopIteration) as stop:
        next(gen)  # a Phase-3 round makes no bid request
    assert stop.value.value.phase == "improve"

    def answer(_):
        raise AssertionError("no bid requests in Phase 3")

    while not all(e.done for e in engines):
        for r in step_many(engines, answer):
            assert r.phase == "improve"
    solo = [mrta_opt.solve(p, "cbba", improve="trade").routes for p in probs]
    assert [e.result().routes for e in engines] == solo
