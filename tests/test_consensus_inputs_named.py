"""Bad input to the consensus engine, its graphs and portfolio, the heuristics and the route
kernels is refused with a project error naming the argument, before any work."""

from __future__ import annotations

import numpy as np
import pytest

import mrta_opt
from mrta_opt import worlds
from mrta_opt.bidders import Bids
from mrta_opt.consensus import (
    CbbaEngine,
    agree_on_cheapest,
    communication_graph,
    run_portfolio,
    step_many,
)
from mrta_opt.errors import (
    InvalidBidError,
    InvalidGraphError,
    InvalidOptionError,
    InvalidSolutionError,
    MrtaError,
)
from mrta_opt.heuristics import improve_routes, sequential_greedy
from mrta_opt.routing import (
    insert_at,
    insertion_cost_table,
    insertion_costs,
    path_array,
)

P = worlds.random_problem(5, 12, seed=0, capacity="tight")  # route limit 4 each


def _converged(engine: CbbaEngine) -> CbbaEngine:
    engine.reset(P)
    while not engine.converged:
        engine.step()
    return engine


# -- bids given to step ------------------------------------------------------------------
def test_a_nan_priority_given_to_step_is_refused_naming_the_cell():
    vals = np.tile(np.arange(12, 0, -1.0), (5, 1))
    prio = vals.copy()
    prio[0, 11] = np.nan
    with pytest.raises(InvalidBidError, match=r"CbbaEngine.step returned NaN priority .*\[0, 11\]"):
        CbbaEngine().reset(P).step(bids=Bids(vals, prio))


def test_minus_inf_off_the_bundle_is_refused_even_when_the_agent_fills_up_first():
    bids = np.tile(np.arange(12, 0, -1.0), (5, 1))
    bids[2, 11] = -np.inf  # never reached: agent 2 fills its 4 slots with tasks 0..3
    with pytest.raises(InvalidBidError, match=r"-inf bids at \(row, task\) \[\[2, 11\]\]"):
        CbbaEngine().reset(P).step(bids=bids)


def test_bids_given_to_a_phase_three_round_are_refused():
    engine = _converged(CbbaEngine(improve="trade"))
    with pytest.raises(InvalidOptionError, match="Phase-3 round, which takes none"):
        engine.step(bids=np.full((5, 12), np.nan))
    assert engine.improver is None  # refused before Phase 3 started


def test_bad_bids_answered_to_step_requests_name_the_answer_not_the_bidder():
    engine = CbbaEngine("marginal").reset(P)
    requests = engine.step_requests()
    next(requests)
    with pytest.raises(InvalidBidError, match="the answer to a CbbaEngine.step_requests request"):
        requests.send(np.full((5, 12), np.nan))


# -- options a mode does not read ------------------------------------------------------------
@pytest.mark.parametrize(
    ("improve", "key", "value"),
    [
        ("route", "chains", True),
        ("none", "chain_tasks", 3),
        ("route", "attempts", 5),
        ("none", "patience", 9),
        ("trade", "attempts", 5),
        ("trade", "patience", 9),
    ],
)
def test_an_improve_option_the_mode_ignores_is_refused_naming_key_and_mode(improve, key, value):
    with pytest.raises(InvalidOptionError, match=rf"improve_options\['{key}'\].*{improve!r}"):
        mrta_opt.solve(P, "cbba", improve=improve, improve_options={key: value})
    with pytest.raises(InvalidOptionError, match="does not read it"):
        CbbaEngine(improve=improve, improve_options={key: value})


@pytest.mark.parametrize("improve", ["none", "route"])
def test_a_message_budget_with_a_mode_that_sends_no_message_is_refused(improve):
    with pytest.raises(InvalidOptionError, match=rf"improve_messages=7 .*{improve!r}"):
        mrta_opt.solve(P, "cbba", improve=improve, improve_messages=7)


# -- sizes and ranges -----------------------------------------------------------------------
@pytest.mark.parametrize("eps", [1.0, 2.0, 10**6])
def test_a_tie_tolerance_of_a_whole_bid_scale_or_more_is_refused(eps):
    with pytest.raises(InvalidOptionError, match=r"tie_eps=.*\[0, 1\)"):
        mrta_opt.solve(P, "cbba", tie_eps=eps, improve="none")


def test_a_chain_length_beyond_its_cap_is_refused_before_any_round():
    with pytest.raises(InvalidOptionError, match=r"improve_options\['chain_tasks'\]=1000000000"):
        mrta_opt.solve(P, "cbba", improve_options={"chain_tasks": 10**9})


def test_a_patience_above_the_round_cap_is_refused_as_never_converging():
    with pytest.raises(InvalidOptionError, match="patience=200 is above max_iterations=100"):
        mrta_opt.solve(P, "cbba", patience=200)
    with pytest.raises(InvalidOptionError, match="patience=8 is above max_iterations=7"):
        CbbaEngine(patience=8).reset(P).run(7)


@pytest.mark.parametrize("name", ["patience", "max_iterations"])
def test_rounds_beyond_a_million_are_refused(name):
    with pytest.raises(InvalidOptionError, match=rf"{name}=1000000000 is invalid"):
        mrta_opt.solve(P, "cbba", **{name: 10**9})


def test_a_portfolio_listing_a_bidder_twice_or_too_many_bidders_is_refused():
    with pytest.raises(InvalidOptionError, match="bidder 'marginal' twice"):
        mrta_opt.solve(P, "cbba", portfolio=["marginal", "path_time", "marginal"])
    with pytest.raises(InvalidOptionError, match="lists 200 bidders"):
        mrta_opt.solve(P, "cbba", portfolio=[f"b{k}" for k in range(200)])


# -- graphs, lifecycle, warm states ---------------------------------------------------------
def test_a_ragged_adjacency_is_an_invalid_graph():
    with pytest.raises(InvalidGraphError, match="rectangular"):
        mrta_opt.solve(P, "cbba", graph=[[1, 1, 1, 1, 1]] * 4 + [[1, 1]])


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [({"graph": "bogus"}, "unknown graph 'bogus'"), ({"graph": "ring", "comm_range": 3}, "ring")],
)
def test_the_engine_refuses_a_bad_graph_when_built_not_first_at_reset(kwargs, words):
    with pytest.raises(InvalidGraphError, match=words):
        CbbaEngine(**kwargs)


@pytest.mark.parametrize("call", ["paths", "assignment", "agreed"])
def test_reading_the_state_before_reset_asks_for_reset(call):
    with pytest.raises(RuntimeError, match=r"call reset\(problem\) first"):
        getattr(CbbaEngine(), call)()


def _warm(edit):
    warm = _converged(CbbaEngine()).state.copy()
    edit(warm)
    return warm


def _set_task_99(w):
    w.bundle[0, 0] = w.path[0, 0] = 99


def _repeat_a_task(w):
    w.bundle[0, 1] = w.bundle[0, 0]


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda w: w.z.__setitem__((0, 0), 7), r"warm state z holds 7 at \(0, 0\)"),
        (lambda w: w.z.__setitem__((1, 2), -3), r"warm state z holds -3"),
        (lambda w: w.y.__setitem__((1, 1), np.nan), r"warm state y holds nan"),
        (lambda w: w.y.__setitem__((1, 1), -np.inf), r"warm state y holds -inf"),
        (lambda w: w.s.__setitem__((0, 1), np.nan), r"warm state s holds nan"),
        (_set_task_99, r"warm state bundle holds 99 at \(0, 0\)"),
        (lambda w: w.length.__setitem__(0, -1), r"warm state length holds -1 at 0"),
        (lambda w: w.length.__setitem__(0, 1), r"warm state bundle holds .* past"),
        (_repeat_a_task, r"bundle of agent 0 holds task \d+ twice"),
        (lambda w: w.in_bundle.__setitem__((4, slice(None)), True), "in_bundle"),
    ],
)
def test_a_warm_state_with_bad_contents_is_refused_naming_the_array(edit, words):
    warm = _warm(edit)
    with pytest.raises(InvalidOptionError, match=words):
        CbbaEngine().reset(P, warm=warm)


# -- portfolio agreement and lockstep -------------------------------------------------------
G = communication_graph("complete", P)


@pytest.mark.parametrize(
    ("kwargs", "words", "error"),
    [
        ({"route_costs": [[np.inf, 1.0]] * 5}, r"route_costs\[0, 0\] is inf", InvalidSolutionError),
        ({"route_costs": [[np.nan, 1.0]] * 5}, r"route_costs\[0, 0\] is nan", InvalidSolutionError),
        ({"route_costs": np.ones((4, 2))}, r"= \(5, n_runs >= 1\)", InvalidSolutionError),
        ({"drop_prob": 1.5, "rng": np.random.default_rng(0)}, "drop_prob=1.5", InvalidOptionError),
        ({"drop_prob": -3}, "drop_prob=-3", InvalidOptionError),
        ({"max_rounds": -1}, "max_rounds=-1", InvalidOptionError),
        ({"graph": "complete"}, "graph must be a CommGraph", InvalidOptionError),
    ],
)
def test_agreement_on_the_cheapest_run_refuses_bad_costs_and_settings(kwargs, words, error):
    args = {"graph": G, "route_costs": [[2.0, 1.0]] * 5, **kwargs}
    with pytest.raises(error, match=words):
        agree_on_cheapest(args.pop("graph"), args.pop("route_costs"), **args)


def test_a_portfolio_of_no_engines_is_refused():
    with pytest.raises(InvalidOptionError, match="run_portfolio: engines"):
        run_portfolio([], P, 10)


def test_step_many_refuses_a_non_engine_and_a_short_answer():
    with pytest.raises(InvalidOptionError, match=r"engines\[0\] is NoneType"):
        step_many([None], lambda reqs: [])
    with pytest.raises(InvalidBidError, match="answer returned 0 bids for 1 requests"):
        step_many([CbbaEngine().reset(P)], lambda reqs: [])


# -- heuristics -----------------------------------------------------------------------------
GREEDY = sequential_greedy(P)


@pytest.mark.parametrize(
    ("routes", "words"),
    [
        (((7, 10, 2, 1, 5, 4, 11, 8, 6, 9, 3, 0), (), (), (), ()), "above capacity 4"),
        (((0, 1), (), (), (), ()), "10 tasks are not assigned"),
        (GREEDY[:2], "2 routes but the problem has 5 agents"),
        (((0, 1.5), (), (), (), ()), "non-integer task index 1.5"),
    ],
)
def test_improving_an_infeasible_allocation_is_refused(routes, words):
    with pytest.raises(InvalidSolutionError, match=words):
        improve_routes(P, routes)


def test_improving_routes_that_visit_a_task_twice_is_refused_instead_of_looping():
    loose = worlds.random_problem(3, 6, seed=0)
    assert loose.route_limits.min() >= 3
    with pytest.raises(InvalidSolutionError, match="task 1 is visited twice by agent 0"):
        improve_routes(loose, ((0, 1, 1), (2, 3), (4, 5)))


@pytest.mark.parametrize("passes", [-1, 0, True, 1.5])
def test_improve_routes_refuses_a_pass_count_that_is_not_a_positive_int(passes):
    with pytest.raises(InvalidOptionError, match="max_passes="):
        improve_routes(P, GREEDY, passes)


@pytest.mark.parametrize(
    ("score", "words"),
    [
        (lambda p, a, path, d: np.full(p.n_tasks, np.nan), "score returned NaN for agent 0"),
        (lambda p, a, path, d: np.zeros(3), r"shape \(3,\) for agent 0"),
        (5, "score must be callable"),
    ],
)
def test_sequential_greedy_refuses_a_broken_score_by_name(score, words):
    with pytest.raises(InvalidOptionError, match=words):
        sequential_greedy(P, score=score)


# -- route kernels --------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("call", "words"),
    [
        (lambda: insertion_costs(P, [[1.7]]), r"paths\[0\] holds 1.7"),
        (lambda: insertion_costs(P, [["1"]]), r"paths\[0\] holds '1'"),
        (lambda: insertion_costs(P, [[0, -2]]), r"paths\[0\] holds -2"),
        (lambda: insertion_costs(P, [[True]]), r"paths\[0\] holds True"),
        (lambda: insertion_costs(P, [[99]]), r"paths\[0, 0\] is 99"),
        (lambda: insertion_costs(P, np.array([[1.7, 2.2]])), "int array"),
        (lambda: insertion_costs(P, np.array([[0, -1, 2]])), r"paths\[0, 2\] is 2"),
        (lambda: insertion_costs(P, None), "paths must be a sequence"),
        (lambda: insertion_costs(P, [[0]], [-1]), "agents must be 1 agent indices"),
        (lambda: insertion_costs(P, [[0]], [7]), "agents must be"),
        (lambda: insertion_costs(P, [[0]], [1.9]), "agents must be"),
        (lambda: insertion_costs(P, [[0], [1]], [3]), "agents must be 2 agent indices"),
        (lambda: insertion_cost_table(P, np.array([[99]])), r"insertion_cost_table: paths\[0, 0\]"),
        (lambda: insert_at((1, 2, 3), 9, -1), "position=-1"),
        (lambda: insert_at((1, 2, 3), 9, 1.5), "position=1.5"),
        (lambda: insert_at((1, 2, 3), "x", 0), "task='x'"),
        (lambda: path_array([[1.7]]), r"path_array: paths\[0\] holds 1.7"),
        (lambda: path_array([[1, 2]], -5), "width=-5"),
        (lambda: path_array([[1, 2]], 10**12), "width=1000000000000"),
    ],
)
def test_route_kernels_refuse_indices_that_are_not_tasks_or_agents(call, words):
    with pytest.raises(InvalidOptionError, match=words):
        call()


def test_every_refusal_here_is_a_project_error():
    for call in (
        lambda: insertion_costs(P, [[99]]),
        lambda: improve_routes(P, GREEDY[:2]),
        lambda: agree_on_cheapest(G, np.ones((4, 2))),
    ):
        with pytest.raises(MrtaError):
            call()
