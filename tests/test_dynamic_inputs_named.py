"""Dynamic missions and studies: every input read as given, checked up front, refused by name.

Event iterators serve every policy, every argument of ``simulate`` and
``dynamic_study`` is checked before the first solve, an event that cuts the
communication graph apart is a mission event error, and the sizes of random
sequences are bounded together.
"""

from __future__ import annotations

import math
import time
from decimal import Decimal
from fractions import Fraction

import numpy as np
import pytest

from mrta_opt import worlds
from mrta_opt.dynamic import (
    MAX_EVENT_TASKS,
    AgentFails,
    AgentJoins,
    DisconnectedTeamError,
    Mission,
    MissionEventError,
    TasksAppear,
    TasksDone,
    random_events,
    simulate,
    standard_events,
)
from mrta_opt.dynamic import scenario as scenario_module
from mrta_opt.errors import CommunicationGraphError, InvalidOptionError
from mrta_opt.studies import dynamic_study

LINE3 = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=bool)


@pytest.fixture(scope="module")
def small():
    return worlds.random_problem(3, 6, seed=0)


@pytest.fixture
def no_solve(monkeypatch):
    """Fail the test if ``simulate`` solves anything (a reference MILP or a first allocation)."""

    def refuse(*args, **kwargs):
        raise AssertionError("solved before every argument was checked")

    monkeypatch.setattr(scenario_module, "solve", refuse)
    monkeypatch.setattr(Mission, "_allocate", refuse)


# -- simulate: events are read once, for every policy ------------------------------------------
def test_simulate_runs_a_generator_of_events_under_every_policy(small):
    events = standard_events(small)
    table = simulate(small, (e for e in events), policies=("warm", "cold"), reference=False)
    assert table["policy"].value_counts().to_dict() == {"warm": 5, "cold": 5}
    again = simulate(small, events, policies=("warm", "cold"), reference=False)
    assert table.drop(columns="wall_s").equals(again.drop(columns="wall_s"))


def test_simulate_runs_an_iterator_of_events_under_every_policy(small):
    events = iter([TasksAppear(tasks=[[1.0, 1.0]]), TasksAppear(tasks=[[2.0, 2.0]])])
    table = simulate(small, events, policies=("warm", "partial_reset", "cold"), reference=False)
    assert len(table) == 6 and table["error"].isna().all()
    assert table.groupby("policy")["step"].apply(list).to_dict() == {
        "cold": [1, 2], "partial_reset": [1, 2], "warm": [1, 2],
    }  # fmt: skip


# -- simulate: every argument before anything is solved --------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [({"policies": ("warm", "bogus")}, "unknown policies 'bogus'"),
     ({"policies": ("cold", 3)}, "unknown policies 3"),
     ({"policies": ("warm", "warm")}, "'warm' more than once"),
     ({"policies": ()}, "policies is empty"),
     ({"policies": ("warm", "cold"), "bidder": "nope"}, "nope"),
     ({"policies": ("warm", "cold"), "drop_prob": 2.0}, "drop_prob"),
     ({"policies": ("warm", "cold"), "colour": "red"}, "colour"),
     ({"policies": ("warm", "cold"), "replan": "cold"}, "replan"),
     ({"policies": ("warm", "cold"), "seed": -1}, "simulate: .*seed"),
     ({"policies": ("warm", "cold"), "seed": 1.5}, "simulate: .*seed"),
     ({"policies": ("warm", "cold"), "graph": np.ones((2, 2), dtype=bool)}, "shape")],
)  # fmt: skip
def test_simulate_checks_every_argument_before_solving(small, no_solve, kwargs, match):
    t0 = time.perf_counter()
    with pytest.raises(InvalidOptionError, match=match):
        simulate(small, standard_events(small), **kwargs)
    assert time.perf_counter() - t0 < 5.0


@pytest.mark.parametrize(
    "events, match",
    [(TasksAppear(tasks=[[1.0, 1.0]]), "one event"), ("TasksDone", "str"), (3, "int"),
     ({"step": TasksDone(agent=0)}, "dict"),
     ([TasksAppear(tasks=[[1.0, 1.0]]), "teleport"], r"events\[1\] is str"),
     ([None], r"events\[0\] is NoneType")],
)  # fmt: skip
def test_simulate_refuses_what_is_not_events_before_solving(small, no_solve, events, match):
    with pytest.raises(InvalidOptionError, match=f"simulate: .*{match}"):
        simulate(small, events, policies=("warm",))


def test_simulate_refuses_endless_events(small, no_solve, monkeypatch):
    monkeypatch.setattr(scenario_module, "MAX_EVENTS", 50)

    def endless():
        while True:
            yield TasksAppear(tasks=[[1.0, 1.0]])

    with pytest.raises(InvalidOptionError, match="more than the limit of 50 events"):
        simulate(small, endless(), policies=("warm",))


def test_simulate_checks_every_policy_of_milp_options_up_front(small, no_solve):
    with pytest.raises(InvalidOptionError, match="time_limit"):
        simulate(small, [TasksAppear(tasks=[[1.0, 1.0]])], policies=("warm", "milp"),
                 reference=False, milp_options={"time_limit": -3})  # fmt: skip


def test_mission_check_allocates_nothing(small, no_solve):
    setup = Mission.check(small, replan="cold", graph=LINE3)
    assert setup.replan == "cold" and setup.adjacency.tolist() == LINE3.tolist()
    with pytest.raises(InvalidOptionError, match="replan"):
        Mission.check(small, replan="later")


# -- an event that cuts the communication graph apart -------------------------------------
def test_a_failure_that_disconnects_an_explicit_graph_is_a_mission_event_error(small):
    m = Mission(small, graph=LINE3)
    before = (m.problem, m.agent_ids.tolist(), m.world.routes, len(m.history))
    with pytest.raises(DisconnectedTeamError, match=r"AgentFails\(agent=1\).*explicit") as info:
        m.apply(AgentFails(agent=1))
    assert isinstance(info.value, MissionEventError)
    assert isinstance(info.value, CommunicationGraphError)  # as the graph's own error
    assert "agents left, [0, 2]" in str(info.value)
    assert (m.problem, m.agent_ids.tolist(), m.world.routes, len(m.history)) == before
    r = m.apply(AgentFails(agent=2))  # an end of the line: the rest stays connected
    assert m.agent_ids.tolist() == [0, 1] and sum(map(len, r.solution.routes)) == small.n_tasks


def test_simulate_records_a_disconnecting_event_and_goes_on(small):
    events = [AgentFails(agent=1), TasksAppear(tasks=[[1.0, 1.0]]), AgentFails(agent=0)]
    table = simulate(small, events, policies=("warm", "cold", "milp"), reference=False,
                     graph=LINE3, milp_options={"time_limit": 10})  # fmt: skip
    assert len(table) == 9
    for policy in ("warm", "cold"):
        rows = table[table["policy"] == policy]
        assert rows["error"].iloc[0].startswith("DisconnectedTeamError: AgentFails(agent=1)")
        assert rows["error"].iloc[1:].isna().all()  # the mission kept its state and went on
        assert rows["n_agents"].iloc[1:].tolist() == [3, 2]
    milp = table[table["policy"] == "milp"]  # the centralised policy reads no graph
    assert milp["error"].isna().all() and milp["n_agents"].tolist() == [2, 2, 1]


def test_an_agent_joining_beyond_a_fixed_range_is_a_mission_event_error():
    p = worlds.random_problem(3, 5, seed=1, side=10.0)
    m = Mission(p, graph="geometric", comm_range=100.0)
    far = [1e3, 1e3]
    with pytest.raises(DisconnectedTeamError, match=r"AgentJoins.*'geometric'.*comm_range=100"):
        m.apply(AgentJoins(start=far))
    assert m.agent_ids.tolist() == [0, 1, 2]
    m.apply(AgentJoins(start=[5.0, 5.0]))
    assert m.agent_ids.tolist() == [0, 1, 2, 3]
    assert Mission(p, graph="geometric").apply(AgentJoins(start=far)).solution is not None


def test_a_graph_disconnected_from_the_start_is_refused_before_solving(small, no_solve):
    apart = np.zeros((3, 3), dtype=bool)
    with pytest.raises(CommunicationGraphError, match="disconnected"):
        simulate(small, [TasksAppear(tasks=[[1.0, 1.0]])], graph=apart)


# -- random_events: the sizes together -----------------------------------------------------
@pytest.mark.parametrize(
    "kwargs",
    [{"n_events": 2, "arrival_rate": 1e6, "p_done": 0, "p_fail": 0, "p_join": 0},
     {"n_events": 2, "arrival_rate": 1e6},
     {"n_events": 4, "arrival_rate": 250_001, "p_done": 0, "p_fail": 0, "p_join": 0},
     {"n_events": 10**6, "arrival_rate": 10.0}],
)  # fmt: skip
def test_random_events_bounds_the_expected_new_tasks(small, kwargs):
    t0 = time.perf_counter()
    with pytest.raises(InvalidOptionError, match="random_events: n_events=.*arrival_rate=.*"
                       "above the limit of 1,000,000 .*MAX_EVENT_TASKS"):  # fmt: skip
        random_events(small, **kwargs)
    assert time.perf_counter() - t0 < 2.0
    assert MAX_EVENT_TASKS == worlds.MAX_TASKS


def test_random_events_bounds_the_default_arrival_rate_too():
    p = worlds.random_problem(2, 1000, seed=0)  # default rate 50
    with pytest.raises(InvalidOptionError, match=r"arrival_rate=50 \(the default"):
        random_events(p, n_events=10**6)


def test_random_events_under_the_bound_are_drawn_as_before(small):
    only_done = random_events(small, n_events=50, arrival_rate=1e6, p_done=1)
    assert len(only_done) == 50 and all(not isinstance(e, TasksAppear) for e in only_done)
    no_arrival = random_events(small, n_events=50, arrival_rate=1e6, p_done=0.5, p_join=0.5)
    assert all(not isinstance(e, TasksAppear) for e in no_arrival)
    few = random_events(small, n_events=4, arrival_rate=10, p_done=0, p_fail=0, p_join=0)
    assert all(isinstance(e, TasksAppear) for e in few)


# -- real numbers of any type; ragged positions --------------------------------------------
@pytest.mark.parametrize(
    "p_done, p_fail, arrival_rate",
    [(Decimal("0.25"), Decimal("0.125"), Decimal("2")), (Fraction(1, 4), Fraction(1, 8), 2),
     (np.float32(0.25), np.float16(0.125), np.int64(2)), (0.25, 0.125, np.float64(2))],
)  # fmt: skip
def test_random_events_reads_every_real_number_type(small, p_done, p_fail, arrival_rate):
    got = random_events(small, seed=4, n_events=30, p_done=p_done, p_fail=p_fail,
                        p_join=Fraction(1, 8), arrival_rate=arrival_rate)  # fmt: skip
    want = random_events(small, seed=4, n_events=30, p_done=0.25, p_fail=0.125, p_join=0.125,
                         arrival_rate=2.0)  # fmt: skip
    assert got == want


@pytest.mark.parametrize("start", [[[1, 2], [3]], [[1.0, 2.0], [3.0, 4.0, 5.0]], [[1.0], 2.0]])
def test_a_ragged_start_is_an_invalid_event(small, start):
    m = Mission(small)
    with pytest.raises(MissionEventError, match="AgentJoins start .*ragged"):
        m.apply(AgentJoins(start=start))
    assert m.problem == small


def test_ragged_new_tasks_are_an_invalid_event(small):
    m = Mission(small)
    with pytest.raises(MissionEventError, match="TasksAppear tasks .*ragged"):
        m.apply(TasksAppear(tasks=[[1.0, 2.0], [3.0]]))


def test_simulate_records_a_ragged_start_in_its_row(small):
    table = simulate(small, [AgentJoins(start=[[1, 2], [3]])], policies=("warm",),
                     reference=False)  # fmt: skip
    assert table["error"].iloc[0].startswith("InvalidEventError: AgentJoins start")


# -- dynamic_study ------------------------------------------------------------------------
@pytest.mark.parametrize(
    "seeds, match",
    [([1.7, True], r"seeds\[0\]=1.7"), ([1, True], r"seeds\[1\]=True"),
     ("12", "list or tuple"), (12, "list or tuple"), (np.array([1, 2]), "list or tuple"),
     ({1, 2}, "list or tuple"), ([], "empty"), ([-1], r"seeds\[0\]=-1"),
     ([0, 2, 0], "0 more than once"), ([2.0], r"seeds\[0\]"), ([math.nan], r"seeds\[0\]")],
)  # fmt: skip
def test_dynamic_study_reads_seeds_strictly(small, no_solve, seeds, match):
    with pytest.raises(InvalidOptionError, match=f"dynamic_study: .*{match}"):
        dynamic_study([small], seeds=seeds, reference=False)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"scenario": "standard", "n_events": 50}, "n_events=50 is read only by scenario='random'"),
     ({"n_events": 3}, "n_events"), ({"seed": 3}, "seed are set by the study"),
     ({"world": "x"}, "world are set by the study"),
     ({"scenario": "random", "n_events": 2.5}, "n_events"),
     ({"scenario": "random", "n_events": 10**7}, "n_events"),
     ({"policies": ("warm", "bogus")}, "bogus"), ({"colour": "red"}, "colour"),
     ({"scenario": 3}, "unknown scenario")],
)  # fmt: skip
def test_dynamic_study_refuses_what_it_would_not_read(small, no_solve, kwargs, match):
    with pytest.raises(InvalidOptionError, match=match):
        dynamic_study([small], reference=False, **kwargs)


def test_dynamic_study_checks_every_world_before_solving(small, no_solve):
    with pytest.raises(InvalidOptionError, match=r"dynamic_study: worlds\[1\]"):
        dynamic_study([small, "world"], reference=False)
    with pytest.raises(InvalidOptionError, match="dynamic_study: worlds must be"):
        dynamic_study(small, reference=False)
    big = worlds.random_problem(2, 1000, seed=0)  # its default arrival rate is too high
    with pytest.raises(InvalidOptionError, match=r"world 1.*MAX_EVENT_TASKS"):
        dynamic_study([small, big], scenario="random", n_events=600_000, reference=False)


def test_dynamic_study_runs_each_given_seed(small):
    t = dynamic_study(iter([small]), seeds=[np.int64(2), 5], reference=False,
                      policies=("warm",))  # fmt: skip
    assert t["seed"].tolist() == [2] * 5 + [5] * 5
    r = dynamic_study([small], scenario="random", seeds=(1,), n_events=3, reference=False,
                      policies=("warm",))  # fmt: skip
    assert len(r) == 3
    empty = dynamic_study([], reference=False)
    assert empty.empty and list(empty.columns) == list(scenario_module.SCENARIO_COLUMNS)
