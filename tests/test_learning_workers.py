"""Rollouts in worker processes: the same episodes as in this process, for the same seed."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from learning.data import TrainingWorld, labelled
from learning.rollout import Episodes, merge_episodes
from learning.workers import (
    RolloutSpec,
    RolloutWorkers,
    balanced_shares,
    play_share,
    world_cost,
)
from mrta_opt import worlds

FIELDS = ("states", "rewards", "reward_terms", "trade_terms", "truncations", "step_world",
          "step_round", "cut_world", "final_eta", "final_eta_trade", "rounds")  # fmt: skip


def _world(seed: int) -> TrainingWorld:
    return labelled(worlds.random_problem(3, 7, seed=seed, capacity="tight"))


def _same(a: Episodes, b: Episodes) -> None:
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.truncated == b.truncated
    da, db = a.decisions, b.decisions
    for name in ("world", "agent", "seq_step", "obs", "choice", "logp", "round", "choice_world"):
        assert getattr(da, name) == getattr(db, name), name
    for fa, fb in zip(da.features, db.features):
        np.testing.assert_array_equal(fa, fb)


@pytest.fixture(scope="module")
def setup():
    torch.set_num_threads(1)
    ws = [_world(k) for k in range(4)]
    spec = RolloutSpec(arch="nam", net={"hidden": 8}, objective="trade")
    actor = spec.actor()
    torch.manual_seed(0)
    with torch.no_grad():  # a policy that moves: the episodes depend on the weights
        actor.net.w3.normal_(0, 0.5)
        actor.log_tau.fill_(np.log(0.2))
    index = [0, 0, 1, 1, 2, 2, 3, 3]
    return ws, spec, actor, index


def test_worker_processes_play_the_episodes_this_process_plays(setup):
    """Two workers, each playing one contiguous share, give bitwise the episodes of the
    same two shares played here: the weights are shipped, the random streams are the
    episodes' own, and each share's batched forward has the same shapes in both."""
    ws, spec, actor, index = setup
    here = merge_episodes([
        play_share(actor, spec, [ws[i] for i in index[:4]], seed=11, first=0),
        play_share(actor, spec, [ws[i] for i in index[4:]], seed=11, first=4),
    ])  # fmt: skip
    with RolloutWorkers(2, ws, spec) as pool:
        there = pool.play(actor, index, seed=11)
        again = pool.play(actor, index, seed=11)
        other = pool.play(actor, index, seed=12)
    _same(here, there)
    _same(there, again)  # deterministic per seed
    assert other.decisions.choice != there.decisions.choice  # the seed does matter
    assert (there.trade_terms >= 0).all() and np.isfinite(there.final_eta_trade).all()


def test_episodes_do_not_depend_on_how_the_batch_is_split(setup):
    """With the untrained network (its output is exactly 0 on every float path) one share
    and two shares give the same episodes: each episode's draws are its own."""
    ws, spec, _, index = setup
    fresh = spec.actor()
    with torch.no_grad():
        fresh.log_tau.fill_(np.log(0.2))
    whole = play_share(fresh, spec, [ws[i] for i in index], seed=3, first=0)
    split = merge_episodes([
        play_share(fresh, spec, [ws[i] for i in index[:3]], seed=3, first=0),
        play_share(fresh, spec, [ws[i] for i in index[3:]], seed=3, first=3),
    ])  # fmt: skip
    order = np.lexsort((whole.step_round, whole.step_world))
    order2 = np.lexsort((split.step_round, split.step_world))
    for name in ("rewards", "trade_terms", "step_world", "step_round"):
        np.testing.assert_array_equal(getattr(whole, name)[order], getattr(split, name)[order2])
    np.testing.assert_array_equal(whole.final_eta_trade, split.final_eta_trade)
    key = sorted(zip(whole.decisions.choice_world, whole.decisions.round, whole.decisions.choice))
    key2 = sorted(zip(split.decisions.choice_world, split.decisions.round, split.decisions.choice))
    assert key == key2


@pytest.mark.slow
def test_a_training_run_with_two_workers_writes_its_outputs(tmp_path):
    from learning.config import TrainConfig
    from learning.train import train
    from mrta_opt.dataset_builder import build_dataset

    build_dataset("mini", worlds.validation_set(3, 8, seed=5, capacity="tight"),
                  cache_dir=tmp_path, workers=1, progress=False)  # fmt: skip
    cfg = TrainConfig(arch="nam", net={"hidden": 8}, datasets=[str(tmp_path / "mini.json")],
                      data_dir=".", held_out=0.25, eval_worlds=2, updates=2, worlds_per_update=3,
                      rollouts_per_world=2, epochs=1, minibatches=1, eval_every=2,
                      checkpoint_every=2, out_dir=str(tmp_path / "runs"), seed=2, workers=2,
                      objective="trade")  # fmt: skip
    run = train(cfg, progress=False)
    rows = (run / "log.csv").read_text().splitlines()
    assert len(rows) == 3 and (run / "best.pt").is_file() and (run / "checkpoint.pt").is_file()


@given(st.lists(st.floats(0.5, 100.0), min_size=0, max_size=40), st.integers(1, 6))
def test_balanced_shares_are_contiguous_and_near_equal_in_cost(costs, n):
    shares = balanced_shares(costs, n)
    assert len(shares) == min(n, len(costs))
    assert all(s.size for s in shares)
    joined = np.concatenate(shares) if shares else np.zeros(0, dtype=np.intp)
    np.testing.assert_array_equal(joined, np.arange(len(costs)))
    if costs:
        total, most = sum(costs), max(costs)
        for s in shares:
            assert sum(costs[i] for i in s) <= total / len(shares) + most + 1e-9


def test_a_batch_ordered_by_size_is_shared_by_cost_not_by_count():
    small, large = [world_cost(_world(0))] * 6, [400.0] * 2  # six 3x7 worlds, then two 20x20
    shares = balanced_shares(small + large, 2)
    assert [s.tolist() for s in shares] == [[0, 1, 2, 3, 4, 5, 6], [7]]
    equal = balanced_shares([1.0] * 8, 2)
    assert [s.tolist() for s in equal] == [[0, 1, 2, 3], [4, 5, 6, 7]]
