"""Bad arguments to the training environments and the world generators are refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from learning.data import labelled
from learning.env import VecCbbaEnv
from learning.rewards import RewardWeights
from mrta_opt import CbbaEngine, InvalidProblemError, worlds
from mrta_opt.errors import InvalidBidError, InvalidOptionError
from mrta_opt.problem import MAX_COORDINATE


@pytest.fixture(scope="module")
def world():
    return labelled(worlds.random_problem(3, 6, seed=4, capacity="tight"), "bruteforce")


def _engine() -> CbbaEngine:
    return CbbaEngine("warped")


def _env(world, **kw) -> VecCbbaEnv:
    return VecCbbaEnv([world], _engine, RewardWeights(), **kw)


@pytest.mark.parametrize("max_rounds", [0, -1, 1.7, True, "5"])
def test_vec_env_refuses_a_bad_round_cap(world, max_rounds):
    with pytest.raises(InvalidOptionError, match="max_rounds"):
        _env(world, max_rounds=max_rounds)


def test_vec_env_refuses_worlds_engines_and_weights_of_the_wrong_type(world):
    with pytest.raises(InvalidOptionError, match=r"worlds\[0\] is a Problem"):
        VecCbbaEnv([world.problem], _engine, RewardWeights())
    with pytest.raises(InvalidOptionError, match="worlds must be a sequence"):
        VecCbbaEnv(world, _engine, RewardWeights())
    with pytest.raises(InvalidOptionError, match="make_engine must be callable"):
        VecCbbaEnv([world], None, RewardWeights())
    with pytest.raises(InvalidOptionError, match="weights must be a RewardWeights"):
        VecCbbaEnv([world], _engine, None)
    with pytest.raises(InvalidOptionError, match="must return a CbbaEngine"):
        VecCbbaEnv([world], lambda: "warped", RewardWeights()).reset()


@pytest.mark.parametrize("seed", [-1, True, 1.5, "a"])
def test_vec_env_reset_refuses_a_bad_seed(world, seed):
    with pytest.raises(InvalidOptionError, match="seed"):
        _env(world).reset(seed)


def test_vec_env_must_be_reset_before_use(world):
    env = _env(world)
    for call in (lambda: env.step(lambda reqs: []), env.state, lambda: env.observations(0)):
        with pytest.raises(RuntimeError, match="reset"):
            call()


@pytest.mark.parametrize("k", [-1, 1, True, 0.0])
def test_vec_env_world_index_does_not_wrap_or_coerce(world, k):
    env = _env(world)
    env.reset(0)
    with pytest.raises(InvalidOptionError, match="world index"):
        env.observations(k)
    with pytest.raises(InvalidOptionError, match="world index"):
        env.state_of(k)


def test_vec_env_refuses_a_step_once_every_world_is_done(world):
    env = _env(world)
    env.reset(0)
    bid = env.engines[0].bidder.bid
    while env.active.size:
        env.step(lambda reqs: [bid(v) for _, v in reqs])
    with pytest.raises(RuntimeError, match="every world is done"):
        env.step(lambda reqs: [bid(v) for _, v in reqs])


@pytest.fixture()
def penv(world):
    pytest.importorskip("pettingzoo")
    from learning.parallel_env import CbbaParallelEnv

    env = CbbaParallelEnv(world, _engine, RewardWeights(), max_rounds=8)
    env.reset(seed=0)
    return env


@pytest.mark.parametrize(
    "bids, match",
    [(np.zeros(5), "shape"), (np.zeros(1), "shape"), (3.0, "shape"), (np.zeros((6, 1)), "shape"),
     (np.full(6, np.nan), "not finite"), (np.full(6, np.inf), "not finite"),
     (np.full(6, "1"), "dtype"), (np.full(6, 1 + 1j), "dtype"), (np.ones(6, bool), "dtype"),
     (None, "dtype")],
)  # fmt: skip
def test_parallel_env_refuses_bids_that_are_not_one_finite_real_per_task(penv, bids, match):
    with pytest.raises(InvalidBidError, match=match):
        penv.step({"agent_0": bids})


@pytest.mark.parametrize("actions", [{"agent_9": np.zeros(6)}, {0: np.zeros(6)}, [np.zeros(6)],
                                     None])  # fmt: skip
def test_parallel_env_refuses_actions_for_no_agent(penv, actions):
    with pytest.raises(InvalidOptionError, match="actions"):
        penv.step(actions)


def test_parallel_env_refuses_a_step_outside_an_episode_and_unknown_names(penv):
    with pytest.raises(InvalidOptionError, match="agent"):
        penv.action_space("agent_7")
    with pytest.raises(InvalidOptionError, match="agent"):
        penv.observation_space(0)
    with pytest.raises(InvalidOptionError, match="seed"):
        penv.reset(seed=-1)
    penv.reset(seed=0)
    for _ in range(40):
        penv.step({})
        if not penv.agents:
            break
    with pytest.raises(RuntimeError, match="reset"):
        penv.step({})


@pytest.mark.parametrize("policy", [0, -1, -5])
def test_an_int_capacity_policy_below_one_is_refused(policy):
    with pytest.raises(InvalidProblemError, match="resolve_capacity: capacity policy"):
        worlds.resolve_capacity(policy, 2, 3)
    with pytest.raises(InvalidProblemError, match="family_set: capacity policy"):
        worlds.family_set("depot", 2, 1, capacity=policy)


def test_a_rectangular_world_past_the_coordinate_limit_names_its_side():
    rng = np.random.default_rng(0)
    with pytest.raises(InvalidProblemError, match="family_world: side="):
        worlds.family_world(rng, "rectangular", 2, 3, MAX_COORDINATE)
