"""Options that the chosen mode never reads, or values that make an option meaningless, are
refused by name: ``improve_rounds`` with ``improve="none"``, warm timestamps after round 0
(news from a round still to come) and a bidder ``reward`` <= 0 (no bid could ever win)."""

from __future__ import annotations

import numpy as np
import pytest

import mrta_opt
from mrta_opt import worlds
from mrta_opt.bidders import make_bidder
from mrta_opt.cli import main
from mrta_opt.consensus import CbbaEngine
from mrta_opt.errors import InvalidOptionError

P = worlds.random_problem(4, 9, seed=3, capacity="tight")


# -- improve_rounds with a mode that runs no Phase 3 -----------------------------------------
@pytest.mark.parametrize("rounds", [5, 100])
def test_improve_rounds_with_improve_none_is_refused_everywhere(rounds, tmp_path, capsys):
    words = rf"improve_rounds={rounds} is given with improve='none', which does not read it"
    with pytest.raises(InvalidOptionError, match=words):
        CbbaEngine(improve="none", improve_rounds=rounds)
    with pytest.raises(InvalidOptionError, match=words):
        mrta_opt.solve(P, "cbba", improve="none", improve_rounds=rounds)
    world = tmp_path / "w.json"
    mrta_opt.save(P, world)
    assert main(["solve", str(world), "--method", "cbba", "-O", "improve=none",
                 "-O", f"improve_rounds={rounds}"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert f"improve_rounds={rounds} is given with improve='none'" in err
    assert err.count("\n") == 1


def test_improve_rounds_left_out_keeps_its_default_and_is_read_by_every_phase_three():
    assert CbbaEngine().improve_rounds == 100
    assert CbbaEngine(improve="none", improve_rounds=None).improve_rounds == 100
    assert CbbaEngine(improve="route", improve_rounds=3).improve_rounds == 3
    assert CbbaEngine(improve="trade", improve_rounds=1).reset(P).run().info["improve_rounds"] <= 1
    with pytest.raises(InvalidOptionError, match="improve_rounds=0"):
        CbbaEngine(improve="trade", improve_rounds=0)


# -- warm states: timestamps on the new run's clock ------------------------------------------
def _warm_from_a_run(graph="ring"):
    engine = CbbaEngine(graph=graph).reset(P)
    engine.run()
    warm = engine.state.copy()
    warm.s -= warm.s.max()  # the latest is 0, as mrta_opt.dynamic shifts them
    return warm


@pytest.mark.parametrize("value", [0.5, 7.0, np.inf])
def test_a_warm_timestamp_after_round_zero_is_refused_naming_the_agents(value):
    warm = _warm_from_a_run()
    warm.s[1, 2] = value
    with pytest.raises(
        InvalidOptionError,
        match=rf"warm state s holds {value!r} at \(1, 2\): agent 1's timestamp of agent 2 "
        "is after round 0",
    ):
        CbbaEngine(graph="ring").reset(P, warm=warm)


def test_warm_timestamps_at_or_before_round_zero_are_accepted():
    warm = _warm_from_a_run()
    assert warm.s.max() == 0.0
    warm.s[0, 3] = -np.inf  # never heard from
    res = CbbaEngine(graph="ring").reset(P, warm=warm).run()
    assert sorted(t for r in res.routes for t in r) == list(range(P.n_tasks))


# -- bidder rewards --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["marginal", "warped", "path_time", "time_discounted"])
@pytest.mark.parametrize("reward", [0, 0.0, -1.0, -1e9])
def test_a_reward_no_bid_could_win_with_is_refused(name, reward):
    with pytest.raises(InvalidOptionError, match=rf"{name}: option reward={reward!r} .*> 0"):
        make_bidder(name, reward=reward)
    with pytest.raises(InvalidOptionError, match=rf"reward={reward!r}"):
        mrta_opt.solve(P, "cbba", bidder=name, bidder_options={"reward": reward})


@pytest.mark.parametrize("name", ["marginal", "warped", "path_time", "time_discounted"])
def test_a_positive_reward_is_the_bidders_and_wins_tasks(name):
    s = mrta_opt.solve(P, "cbba", bidder=name, bidder_options={"reward": 1e3}, improve="none")
    assert s.info["tasks_completed"] == 0  # every task won by a bid, none filled in after
