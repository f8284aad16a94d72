"""Dynamic missions: event effects, warm re-allocation on the one engine, policies, errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mrta_opt
from mrta_opt import Problem
from mrta_opt.consensus import CbbaEngine
from mrta_opt.dynamic import (
    AgentFails,
    AgentJoins,
    InfeasibleMissionError,
    InvalidEventError,
    Mission,
    TasksAppear,
    TasksDone,
    UnknownAgentError,
    random_events,
    simulate,
    standard_events,
)
from mrta_opt.dynamic.events import Transition, transition
from mrta_opt.dynamic.mission import affected_positions
from mrta_opt.errors import InvalidOptionError


def _world(n_a: int = 4, n_t: int = 10, cap: int | None = 4, seed: int = 0) -> Problem:
    rng = np.random.default_rng(seed)
    return Problem(rng.random((n_a, 2)) * 10, rng.random((n_t, 2)) * 10, cap)


def _covers(m: Mission) -> None:
    seen = sorted(t for r in m.solution.routes for t in r)
    assert seen == list(range(m.problem.n_tasks))
    assert len(m.solution.routes) == m.problem.n_agents
    assert all(len(r) <= lim for r, lim in zip(m.solution.routes, m.problem.route_limits))


def test_tasks_done_moves_start_removes_tasks_and_lowers_capacity() -> None:
    m = Mission(_world())
    a = next(i for i, r in enumerate(m.solution.routes) if len(r) >= 2)
    route = m.solution.routes[a]
    done_ids = {int(m.task_ids[t]) for t in route[:2]}
    last = m.problem.tasks[route[1]].copy()
    m.apply(TasksDone(agent=a, count=2))
    assert m.problem.n_tasks == 8
    assert np.array_equal(m.problem.agents[a], last)
    assert m.problem.capacities.tolist() == [4 if i != a else 2 for i in range(4)]
    assert done_ids.isdisjoint(m.task_ids.tolist()) and len(set(m.task_ids.tolist())) == 8
    _covers(m)


def test_appear_fail_join_keep_stable_ids() -> None:
    m = Mission(_world(), graph="ring")
    m.apply(TasksAppear(tasks=[[1.0, 1.0], [2.0, 2.0]]))
    assert m.task_ids.tolist() == list(range(12))
    assert np.array_equal(m.problem.tasks[-2:], [[1.0, 1.0], [2.0, 2.0]])
    m.apply(AgentFails(agent=1))
    assert m.agent_ids.tolist() == [0, 2, 3]
    r = m.apply(AgentJoins(start=[5.0, 5.0]))
    assert m.agent_ids.tolist() == [0, 2, 3, 4]
    assert np.array_equal(m.problem.agents[-1], [5.0, 5.0])
    assert m.problem.n_agents == 4 and r.info["graph"] == "ring"
    if m.solution.routes[-1]:
        m.apply(TasksDone(agent=4, count=1))
    _covers(m)


def test_warm_reallocation_is_verified_and_counted() -> None:
    p = _world(6, 18, 4)
    m = Mission(p, graph="ring")
    r = m.apply(TasksAppear(tasks=[[3.0, 4.0]]))
    info = r.info
    assert r.policy == "warm" and info["kept"] == 18 and info["freed"] == 1
    assert r.messages == info["consensus_messages"] + info["improve_messages"] > 0
    assert r.iterations == info["consensus_rounds"] + info["improve_rounds"] > 0
    r.solution.verify(m.problem)
    assert r.solution.method == "cbba:warm"


def test_engine_warm_start_checks_the_state() -> None:
    p = _world()
    engine = CbbaEngine()
    engine.reset(p)
    with pytest.raises(InvalidOptionError, match="warm state y has shape"):
        engine.reset(_world(3, 10), warm=engine.state)
    # a warm start from a converged state (its timestamps shifted onto the new run's
    # clock, so that the latest is 0) re-agrees at once
    res = engine.reset(p).run()
    warm = engine.state.copy()
    warm.s -= warm.s.max()
    again = CbbaEngine().reset(p, warm=warm).run()
    assert sorted(map(sorted, again.routes)) == sorted(map(sorted, res.routes))


def test_partial_reset_releases_after_the_first_affected_task() -> None:
    p = _world(3, 9, 4, seed=2)
    m = Mission(p, replan="partial_reset")
    a = max(range(3), key=lambda i: len(m.solution.routes[i]))
    world = m.world
    order = sorted(world.routes[a], key=lambda t: (-world.bids[t], world.routes[a].index(t)))
    # a new task on top of the agent's start: cheaper than any task it holds
    step = transition(world, TasksAppear(tasks=[p.agents[a]]))
    assert affected_positions(step.world.problem, world, step)[a] == 0
    # a new task far away affects nobody
    far = transition(world, TasksAppear(tasks=[[1e4, 1e4]]))
    assert affected_positions(far.world.problem, world, far) == {}
    r = m.apply(TasksAppear(tasks=[p.agents[a]]))
    assert r.info["released"] >= len(order)
    _covers(m)
    assert isinstance(step, Transition)


def test_cold_equals_solve_on_the_new_problem() -> None:
    opts = {"graph": "ring", "drop_prob": 0.1, "seed": 3}
    m = Mission(_world(5, 12, 4), replan="cold", **opts)
    assert m.solution.routes == mrta_opt.solve(_world(5, 12, 4), "cbba", **opts).routes
    for ev in (TasksAppear(tasks=[[2.0, 8.0]]), AgentFails(agent=0), TasksDone(agent=1)):
        if isinstance(ev, TasksDone) and not m.solution.routes[0]:
            continue
        r = m.apply(ev)
        assert r.solution.routes == mrta_opt.solve(m.problem, "cbba", **opts).routes


def test_milp_policy_is_exact_with_per_agent_capacity() -> None:
    p = _world(3, 7, 3, seed=4)
    m = Mission(p, replan="milp", milp_options={"time_limit": 20})
    a = next(i for i, r in enumerate(m.solution.routes) if r)
    r = m.apply(TasksDone(agent=a, count=1))
    assert r.solution.status.value == "optimal" and r.messages == 0
    cold = mrta_opt.solve(m.problem, "cbba")
    assert r.solution.cost <= cold.cost + 1e-9


@pytest.mark.parametrize("bidder", ["marginal", "lstm"])
def test_any_bidder_warm_starts(bidder: str) -> None:
    m = Mission(_world(4, 8, 3), bidder=bidder, graph="line", drop_prob=0.2, seed=1)
    m.apply(TasksAppear(tasks=[[5.0, 5.0]]))
    m.apply(AgentFails(agent=2))
    _covers(m)


def test_explicit_graph_links_a_newcomer_to_its_nearest_agent() -> None:
    p = _world(4, 8, None)
    adj = np.array([[0, 1, 0, 0], [1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0]], dtype=bool)
    m = Mission(p, graph=adj)
    m.apply(AgentJoins(start=p.agents[2] + 0.01))
    assert m.world.adjacency[4].tolist() == [False, False, True, False, False]
    _covers(m)


def _state(m: Mission) -> tuple:
    w = m.world
    return (w.problem, w.task_ids.tolist(), w.agent_ids.tolist(), w.routes, len(m.history))


def test_bad_events_raise_named_errors_and_change_nothing() -> None:
    m = Mission(_world(3, 9, 3))
    before = _state(m)
    empty = next((i for i, r in enumerate(m.solution.routes) if not r), None)
    cases: list[tuple[object, type[Exception], str]] = [
        (AgentFails(agent=7), UnknownAgentError, "unknown agent 7"),
        (TasksDone(agent=0, count=99), InvalidEventError, "cannot have done 99"),
        (TasksDone(agent=0, count=0), InvalidEventError, "integer >= 1"),
        (TasksAppear(tasks=[[np.nan, 1.0]]), InvalidEventError, "NaN"),
        (TasksAppear(tasks=[[1.0, 1.0]]), InfeasibleMissionError, "places left"),
        (AgentJoins(start=[1.0, 2.0, 3.0]), InvalidEventError, "shape"),
        ("teleport", InvalidEventError, "unknown event"),
    ]
    if empty is not None:
        cases.append((TasksDone(agent=empty), InvalidEventError, "has 0 tasks"))
    for event, error, text in cases:
        with pytest.raises(error, match=text):
            m.apply(event)  # type: ignore[arg-type]
        assert _state(m) == before
    m2 = Mission(_world(3, 5, 3))
    m2.apply(AgentFails(agent=1))
    before = _state(m2)
    with pytest.raises(UnknownAgentError, match="agent 1 has failed already"):
        m2.apply(AgentFails(agent=1))
    with pytest.raises(InfeasibleMissionError, match="places left"):
        m2.apply(AgentFails(agent=0))
    assert _state(m2) == before


def test_options_are_checked() -> None:
    with pytest.raises(InvalidOptionError, match="replan"):
        Mission(_world(), replan="lukewarm")
    with pytest.raises(InvalidOptionError, match="warm-starts CBBA"):
        Mission(_world(), method="greedy", replan="warm")
    with pytest.raises(InvalidOptionError, match="does not take"):
        Mission(_world(), colour="red")
    m = Mission(_world(), method="greedy", replan="cold")
    m.apply(TasksAppear(tasks=[[0.0, 0.0]]))
    _covers(m)


_EVENT = st.one_of(
    st.tuples(st.just("done"), st.integers(0, 20), st.integers(1, 2)),
    st.tuples(st.just("appear"), st.integers(1, 3), st.integers(0, 1000)),
    st.tuples(st.just("fail"), st.integers(0, 20), st.just(0)),
    st.tuples(st.just("join"), st.integers(0, 1000), st.just(0)),
)


@settings(max_examples=12, deadline=None)
@given(
    events=st.lists(_EVENT, min_size=1, max_size=5),
    policy=st.sampled_from(["warm", "partial_reset"]),
    seed=st.integers(0, 50),
)
def test_no_task_is_ever_lost_or_duplicated(events, policy, seed) -> None:
    m = Mission(_world(4, 8, 4, seed=seed), replan=policy, graph="ring", drop_prob=0.2, seed=seed)
    for kind, x, y in events:
        rng = np.random.default_rng(x + 7 * y)
        ids = m.agent_ids
        if kind == "done":
            event = TasksDone(agent=int(ids[x % ids.size]), count=y)
        elif kind == "appear":
            event = TasksAppear(tasks=rng.random((x, 2)) * 10)
        elif kind == "fail":
            event = AgentFails(agent=int(ids[x % ids.size]))
        else:
            event = AgentJoins(start=rng.random(2) * 10)
        before = _state(m)
        try:
            m.apply(event)
        except (InvalidEventError, InfeasibleMissionError):
            assert _state(m) == before
        _covers(m)


def test_simulate_table_and_generators() -> None:
    p = _world(4, 10, 4)
    table = simulate(p, standard_events(p, seed=1), policies=("warm", "cold"),
                     milp_options={"time_limit": 10})  # fmt: skip
    assert len(table) == 10 and (table["lost"] == 0).all()
    assert table["event"].tolist()[:5] == [
        "TasksDone", "TasksAppear", "AgentFails", "AgentJoins", "TasksAppear",
    ]  # fmt: skip
    assert (table["eta"] <= 1 + 1e-9).all() and table["proven"].all()
    # the two policies saw the same problems: one exact solve served both
    assert table.groupby("step")["optimum"].nunique().max() == 1
    ev = random_events(p, seed=3, n_events=6)
    assert len(ev) == 6 and ev == random_events(p, seed=3, n_events=6)
    quick = simulate(p, ev, policies=("warm",), reference=False, graph="ring")
    assert len(quick) == 6 and quick["eta"].isna().all()


def test_studies_hook_runs_seeded_worlds_and_sequences() -> None:
    from mrta_opt.studies import dynamic_study

    worlds = [_world(4, 8, 4, seed=s) for s in range(2)]
    kw = {"scenario": "random", "seeds": (0, 1), "n_events": 3, "reference": False}
    t = dynamic_study(worlds, graph="ring", drop_prob=0.2, **kw)
    assert len(t) == 2 * 2 * 3 * 2 and set(t["world"]) == {0, 1} and set(t["seed"]) == {0, 1}
    assert (t["lost"].fillna(0) == 0).all()
    again = dynamic_study(worlds, graph="ring", drop_prob=0.2, **kw)
    assert t.drop(columns="wall_s").equals(again.drop(columns="wall_s"))
    with pytest.raises(InvalidOptionError, match="unknown scenario"):
        dynamic_study(worlds, scenario="chaos")
