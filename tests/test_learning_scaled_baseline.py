"""``baseline = "group-scaled"``: each world's advantages divided by the spread of its returns."""

from __future__ import annotations

import numpy as np
import pytest

import learning.train as train_module
from learning.config import ConfigError, TrainConfig
from learning.rollout import GROUP_STD_FLOOR, group_advantages


def _episodes(returns):
    """One step per episode, so each episode's return is its one reward."""
    rewards = np.asarray(returns, dtype=float)
    return np.arange(len(rewards)), rewards


def test_scaled_advantages_divide_each_world_by_its_spread():
    step_world, rewards = _episodes([0.3, 0.1, 0.05, 0.05])
    groups = [0, 0, 1, 1]
    adv = group_advantages(step_world, rewards, groups, scaled=True)
    spread = 0.1 + GROUP_STD_FLOOR  # returns 0.3 and 0.1: std 0.1
    np.testing.assert_allclose(adv, [0.1 / spread, -0.1 / spread, 0.0, 0.0], atol=1e-12)


def test_every_step_of_an_episode_gets_its_episode_advantage():
    step_world = np.array([0, 0, 1, 1, 1])
    rewards = np.array([0.25, 0.25, 0.1, 0.0, 0.0])  # returns 0.5 and 0.1
    adv = group_advantages(step_world, rewards, [4, 4], scaled=True)
    expected = 0.2 / (0.2 + GROUP_STD_FLOOR)
    np.testing.assert_allclose(adv, [expected] * 2 + [-expected] * 3, atol=1e-12)


def test_worlds_of_different_spread_weigh_alike_when_scaled():
    # world 0's returns spread ten times less than world 1's
    step_world, rewards = _episodes([0.51, 0.49, 0.7, 0.5, 0.3, 0.5])
    groups = [0, 0, 1, 1, 1, 1]
    plain = group_advantages(step_world, rewards, groups)
    scaled = group_advantages(step_world, rewards, groups, scaled=True)
    # return spreads (std) 0.01 and 0.1 * sqrt(2): about a fourteenth apart, one after scaling
    assert plain[:2].std() / plain[2:].std() == pytest.approx(0.1 / np.sqrt(2))
    wide = 0.1 * np.sqrt(2)
    assert scaled[:2].std() / scaled[2:].std() == pytest.approx(
        (0.01 / (0.01 + GROUP_STD_FLOOR)) / (wide / (wide + GROUP_STD_FLOOR))
    )
    assert 0.8 < scaled[:2].std() / scaled[2:].std() < 1.0


def test_the_scaled_baseline_needs_several_rollouts_per_world():
    assert TrainConfig(baseline="group-scaled").baseline == "group-scaled"
    with pytest.raises(ConfigError, match="group-scaled"):
        TrainConfig(baseline="group-scaled", rollouts_per_world=1)


def test_a_run_with_the_scaled_baseline_updates_on_scaled_advantages(tmp_path, monkeypatch):
    from mrta_opt import worlds
    from mrta_opt.dataset_builder import build_dataset

    build_dataset("mini", worlds.validation_set(3, 6, seed=4, capacity="tight"),
                  cache_dir=tmp_path, workers=1, progress=False)  # fmt: skip
    seen = []
    real_update = train_module.ppo_update

    def ppo_update(actor, critic, rollout, *args, **kwargs):
        seen.append(rollout)
        return real_update(actor, critic, rollout, *args, **kwargs)

    monkeypatch.setattr(train_module, "ppo_update", ppo_update)
    cfg = TrainConfig(arch="nam", net={"hidden": 8}, datasets=[str(tmp_path / "mini.json")],
                      data_dir=".", held_out=0.34, eval_worlds=2, updates=2, worlds_per_update=2,
                      rollouts_per_world=3, epochs=1, minibatches=1, eval_every=2,
                      checkpoint_every=2, out_dir=str(tmp_path / "runs"), seed=1,
                      tau=0.5, baseline="group-scaled")  # fmt: skip
    train_module.train(cfg, progress=False)
    assert len(seen) == 2
    for rollout in seen:
        n_episodes = len(rollout.final_eta)
        groups = np.repeat(np.arange(n_episodes // 3), 3)
        expected = group_advantages(rollout.step_world, rollout.rewards, groups, scaled=True)
        np.testing.assert_array_equal(rollout.advantages, expected)
    plain = group_advantages(seen[0].step_world, seen[0].rewards, groups)
    assert np.abs(plain).max() > 0  # the episodes differ, so scaling shows
    assert not np.allclose(seen[0].advantages, plain)
