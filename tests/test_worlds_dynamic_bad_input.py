"""Bad input to the world generators and the dynamic missions: a clear error naming the argument.

Every check here runs before anything is drawn or solved, so the absurd sizes
(``10**15`` worlds, ``10**30`` tasks) fail at once instead of hanging or
allocating terabytes; valid calls give the very worlds they gave before.
"""

from __future__ import annotations

import hashlib
import math
import time

import numpy as np
import pytest

from mrta_opt import InvalidProblemError, worlds
from mrta_opt.dynamic import (
    DoneByRandomAgent,
    FailRandomAgent,
    Mission,
    TasksAppear,
    random_events,
    simulate,
    standard_events,
)
from mrta_opt.errors import InvalidOptionError, UnknownMethodError

BAD_SEEDS = [-1, "x", 1.5, math.nan, True, [1, 2]]


@pytest.fixture(scope="module")
def p5():
    return worlds.validation_set(5, 1)[0]


@pytest.fixture(scope="module")
def small():
    return worlds.random_problem(3, 6, seed=0, capacity="tight")


# -- worlds ------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", BAD_SEEDS)
def test_random_problem_refuses_bad_seeds(seed):
    with pytest.raises(InvalidProblemError, match="random_problem: .*seed"):
        worlds.random_problem(2, 3, seed=seed)


@pytest.mark.parametrize(
    "n_agents, n_tasks, name",
    [(2.5, 3, "n_agents"), (True, 3, "n_agents"), ("2", 3, "n_agents"), (0, 3, "n_agents"),
     (10**7, 3, "n_agents"), (2, 10**30, "n_tasks"), (2, -1, "n_tasks"), (2, 3.0, "n_tasks"),
     (2, math.nan, "n_tasks")],
)  # fmt: skip
def test_random_problem_refuses_bad_sizes(n_agents, n_tasks, name):
    with pytest.raises(InvalidProblemError, match=f"random_problem: .*{name}"):
        worlds.random_problem(n_agents, n_tasks)


def test_random_problem_names_the_limit():
    with pytest.raises(InvalidProblemError, match="n_tasks=.* above the limit of 1,000,000"):
        worlds.random_problem(2, 10**30)
    assert worlds.MAX_AGENTS == worlds.MAX_TASKS == 10**6 and worlds.MAX_WORLDS == 10**7


@pytest.mark.parametrize(
    "call, name",
    [(lambda: worlds.training_set("3"), "n_worlds"),
     (lambda: worlds.training_set(math.nan), "n_worlds"),
     (lambda: worlds.training_set(-1), "n_worlds"),
     (lambda: worlds.training_set(2.0), "n_worlds"),
     (lambda: worlds.training_set(10**15), "n_worlds"),
     (lambda: worlds.training_set(1, seed=-5), "seed"),
     (lambda: worlds.training_set(1, seed="x"), "seed"),
     (lambda: worlds.validation_set(n_agents=5, n_worlds=-1), "n_worlds"),
     (lambda: worlds.validation_set(n_agents=5, n_worlds=10**15), "n_worlds"),
     (lambda: worlds.validation_set(n_agents=5, n_worlds=True), "n_worlds"),
     (lambda: worlds.validation_set("5"), "n_agents"),
     (lambda: worlds.validation_set(5.0), "n_agents"),
     (lambda: worlds.validation_set(10**6), "n_agents"),
     (lambda: worlds.validation_set(5, 1, seed=1.5), "seed"),
     (lambda: worlds.family_set("uniform", 5, 10**15), "n_worlds"),
     (lambda: worlds.family_set("uniform", 5, "3"), "n_worlds"),
     (lambda: worlds.family_set("depot", 5, 1, seed=-1), "seed"),
     (lambda: worlds.family_set("clustered", True), "n_agents")],
)  # fmt: skip
def test_sets_refuse_bad_arguments_at_once(call, name):
    t0 = time.perf_counter()
    with pytest.raises(InvalidProblemError, match=name):
        call()
    assert time.perf_counter() - t0 < 5.0  # refused up front, not after drawing worlds


@pytest.mark.parametrize(
    "make",
    [lambda c: worlds.training_set(0, capacity=c),
     lambda c: worlds.validation_set(5, 0, capacity=c),
     lambda c: worlds.family_set("uniform", 5, 0, capacity=c)],
)  # fmt: skip
def test_sets_check_the_capacity_policy_even_when_empty(make):
    with pytest.raises(InvalidProblemError, match="capacity policy"):
        make("medium")


@pytest.mark.parametrize(
    "args, name",
    [(("tight", 0, 3), "n_agents"), (("tight", 2.5, 3), "n_agents"), (("loose", 2, -1), "n_tasks"),
     (("tight", True, 3), "n_agents"), (("tight", 2, "3"), "n_tasks"),
     (([1], 2, 3), "capacity policy")],
)  # fmt: skip
def test_resolve_capacity_refuses_bad_arguments(args, name):
    with pytest.raises(InvalidProblemError, match=name):
        worlds.resolve_capacity(*args)


def test_world_builders_refuse_bad_arguments():
    rng = np.random.default_rng(0)
    with pytest.raises(InvalidProblemError, match="rng must be a numpy.random.Generator"):
        worlds.paper_world(0, 5, (10, 20))  # type: ignore[arg-type]
    with pytest.raises(InvalidProblemError, match="n_agents"):
        worlds.paper_world(rng, 0, (10, 20))
    with pytest.raises(InvalidProblemError, match=r"task_range\[1\]"):
        worlds.paper_world(rng, 5, (10, 2))
    with pytest.raises(InvalidProblemError, match="task_range"):
        worlds.paper_world(rng, 5, 10)  # type: ignore[arg-type]
    with pytest.raises(InvalidProblemError, match="side_range"):
        worlds.paper_world(rng, 5, (10, 20), side_range=(55.0, 25.0))
    with pytest.raises(InvalidProblemError, match="rng must be"):
        worlds.family_world(None, "uniform", 5, 10, 30.0)  # type: ignore[arg-type]
    with pytest.raises(InvalidProblemError, match="n_tasks"):
        worlds.family_world(rng, "clustered", 5, -1, 30.0)
    with pytest.raises(InvalidProblemError, match="side"):
        worlds.family_world(rng, "depot", 5, 10, math.nan)
    with pytest.raises(InvalidProblemError, match="side"):
        worlds.random_problem(2, 3, side=10**400)  # beyond the float range


def _fingerprint(problems) -> str:
    h = hashlib.sha256()
    for p in problems:
        h.update(p.agents.tobytes() + p.tasks.tobytes() + repr(p.capacity).encode())
    return h.hexdigest()[:16]


def test_valid_calls_give_the_same_worlds_as_before():
    # pinned before the argument checks were added: the generation arithmetic is unchanged
    ps = [
        *worlds.training_set(3),
        *worlds.validation_set(5, 2, capacity="tight"),
        worlds.random_problem(3, 7, seed=1),
        worlds.random_problem(2, 0, side=10, seed=2),
    ]
    ps += [p for f in worlds.WORLD_FAMILIES for p in worlds.family_set(f, 4, 2)]
    assert _fingerprint(ps) == "0b9a0a14f77d2ec9"
    # numpy integers and SeedSequences are seeds as before
    assert worlds.random_problem(3, 5, seed=np.int64(4)) == worlds.random_problem(3, 5, seed=4)
    assert worlds.validation_set(np.int64(5), 2, seed=np.int64(9)) == worlds.validation_set(
        5, 2, seed=9
    )
    ss = np.random.SeedSequence(3)
    assert worlds.random_problem(3, 5, seed=ss) == worlds.random_problem(
        3, 5, seed=np.random.SeedSequence(3)
    )
    assert worlds.validation_set(5, 0) == [] and worlds.resolve_capacity("tight", 4, 0) == 1


# -- dynamic: event generators --------------------------------------------------------------
@pytest.mark.parametrize("share", [math.nan, -1, 0, 5, 1.0000001, math.inf, "0.1", True, None])
def test_standard_events_refuses_bad_shares(p5, share):
    with pytest.raises(InvalidOptionError, match="standard_events: .*share"):
        standard_events(p5, share=share)


@pytest.mark.parametrize("seed", BAD_SEEDS)
def test_standard_events_refuses_bad_seeds(p5, seed):
    with pytest.raises(InvalidOptionError, match="standard_events: .*seed"):
        standard_events(p5, seed=seed)


def test_standard_events_valid_shares_and_problem(p5):
    assert len(standard_events(p5, share=1)) == len(standard_events(p5, share=0.01)) == 5
    assert standard_events(p5, seed=np.int64(3)) == standard_events(p5, seed=3)
    with pytest.raises(TypeError, match="standard_events expects a mrta_opt.Problem"):
        standard_events("world")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "kwargs, name",
    [({"n_events": 10**15}, "n_events"), ({"n_events": -1}, "n_events"),
     ({"n_events": 2.0}, "n_events"), ({"seed": "x"}, "seed"), ({"seed": -1}, "seed"),
     ({"arrival_rate": math.nan}, "arrival_rate"), ({"arrival_rate": 1e12}, "arrival_rate"),
     ({"arrival_rate": -1.0}, "arrival_rate"), ({"p_done": 2}, "p_done"),
     ({"p_fail": math.nan}, "p_fail"), ({"p_join": -0.1}, "p_join")],
)  # fmt: skip
def test_random_events_refuses_bad_arguments(p5, kwargs, name):
    t0 = time.perf_counter()
    with pytest.raises(InvalidOptionError, match=f"random_events: .*{name}"):
        random_events(p5, **kwargs)
    assert time.perf_counter() - t0 < 5.0


def test_random_choosers_check_their_seed():
    with pytest.raises(InvalidOptionError, match="seed"):
        DoneByRandomAgent(seed="x")  # type: ignore[arg-type]
    with pytest.raises(InvalidOptionError, match="count"):
        DoneByRandomAgent(seed=0, count=0)
    with pytest.raises(InvalidOptionError, match="seed"):
        FailRandomAgent(seed=-1)


# -- dynamic: Mission and simulate ----------------------------------------------------------
@pytest.mark.parametrize("milp_options", ["x", ["time_limit"], 3, {1: 2}])
def test_mission_milp_options_must_be_a_mapping(p5, milp_options):
    with pytest.raises(InvalidOptionError, match="Mission: milp_options"):
        Mission(p5, replan="milp", milp_options=milp_options)


@pytest.mark.parametrize(
    "option, value",
    [("time_limit", math.nan), ("threads", True), ("mip_gap", 5), ("graph", "ring")],
)
def test_mission_with_method_milp_checks_its_options(p5, option, value):
    with pytest.raises(InvalidOptionError, match=option):
        Mission(p5, method="milp", replan="cold", **{option: value})


def test_mission_checks_milp_options_before_the_first_event(p5):
    # replan="milp" first solves at the first event: a bad option is refused at once
    with pytest.raises(InvalidOptionError, match="time_limit"):
        Mission(p5, replan="milp", milp_options={"time_limit": math.nan})
    with pytest.raises(InvalidOptionError, match="colour"):
        Mission(p5, replan="milp", milp_options={"colour": "red"})


def test_mission_with_method_milp_uses_its_options(small):
    m = Mission(small, method="milp", replan="cold", formulation="mtz")
    r = m.apply(TasksAppear(tasks=[[1.0, 1.0]]))
    assert m.history[0].info["formulation"] == "mtz" and r.info["formulation"] == "mtz"
    m = Mission(small, method="milp", replan="cold", milp_options={"formulation": "mtz"})
    assert m.history[0].info["formulation"] == "mtz"  # milp_options still apply, as before


def test_mission_refuses_options_it_would_not_read(small):
    with pytest.raises(InvalidOptionError, match="time_limit.*both"):
        Mission(small, method="milp", replan="cold", time_limit=5,
                milp_options={"time_limit": 5})  # fmt: skip
    with pytest.raises(InvalidOptionError, match="milp_options .*read only"):
        Mission(small, replan="warm", milp_options={"time_limit": 5})
    with pytest.raises(InvalidOptionError, match="max_iterations"):
        Mission(small, method="greedy", replan="cold", max_iterations=5)
    with pytest.raises(InvalidOptionError, match="method must be"):
        Mission(small, method=3, replan="cold")  # type: ignore[arg-type]
    with pytest.raises(UnknownMethodError, match="unknown method"):
        Mission(small, method="nope", replan="cold")
    with pytest.raises(InvalidOptionError, match="colour"):
        Mission(small, method="greedy", replan="cold", colour="red")
    assert Mission(small, max_iterations=50).max_iterations == 50
    assert Mission(small).max_iterations == 100


@pytest.mark.parametrize(
    "kwargs, match",
    [({"milp_options": "x"}, "simulate: milp_options"),
     ({"milp_options": {"time_limit": math.nan}}, "time_limit"),
     ({"milp_options": {"time_limit": 5}, "reference": False}, "milp_options .*read only"),
     ({"policies": "warm"}, "policies"), ({"policies": 3}, "policies"),
     ({"reference": "yes"}, "reference")],
)  # fmt: skip
def test_simulate_refuses_bad_arguments(small, kwargs, match):
    with pytest.raises(InvalidOptionError, match=match):
        simulate(small, [TasksAppear(tasks=[[1.0, 1.0]])], **kwargs)


def test_simulate_milp_policy_reads_milp_options(small):
    events = [TasksAppear(tasks=[[1.0, 1.0]])]
    t = simulate(small, events, policies=("cold", "milp"), reference=False,
                 milp_options={"time_limit": 10})  # fmt: skip
    assert len(t) == 2 and t["error"].isna().all()
