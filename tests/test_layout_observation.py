"""Observation ``phi-v6``: ``phi-v5`` plus features of how the tasks lie."""

from __future__ import annotations

import numpy as np
import pytest

from mrta_opt import worlds
from mrta_opt.bidders.neural import features_of, observe
from mrta_opt.bidders.neural.observation import (
    LAYOUT_FEATURES,
    LAYOUT_OBS_VERSION,
    message_of,
    uniform_spacing,
)
from mrta_opt.consensus import CbbaEngine
from mrta_opt.problem import Problem

V6 = features_of(LAYOUT_OBS_VERSION)


def _column(obs, name: str) -> np.ndarray:
    return obs.features[:, :, V6.index(name)]


def test_layout_features_by_hand():
    # four tasks on the corners of a 4 x 2 box: spacing 0.5 sqrt(8 / 4)
    tasks = [[0, 0], [4, 0], [0, 2], [4, 2]]
    p = Problem(agents=[[0, 5], [10, 1]], tasks=tasks, capacity=2)
    obs = observe(CbbaEngine("warped").reset(p).observe(), version=LAYOUT_OBS_VERSION)
    spacing = 0.5 * np.sqrt(2.0)
    assert uniform_spacing(np.array(tasks, dtype=float)) == pytest.approx(spacing)
    # every task's nearest other task is 2 away
    np.testing.assert_allclose(_column(obs, "task_isolation"), 2.0 / spacing, rtol=1e-6)
    np.testing.assert_allclose(_column(obs, "task_clumping"), 2.0 / spacing, rtol=1e-6)
    # agent 0's nearest task is (0, 2), 3 away; agent 1's is (4, 2), sqrt(37) away
    np.testing.assert_allclose(_column(obs, "start_remoteness")[:, 0],
                               [3.0 / spacing, np.sqrt(37.0) / spacing], rtol=1e-6)  # fmt: skip


@pytest.mark.parametrize("seed", range(3))
def test_phi_v6_is_phi_v5_plus_layout_columns(seed):
    p = worlds.random_problem(5, 14, seed=seed, capacity="tight")
    engine = CbbaEngine("warped").reset(p)
    engine.step()
    v5 = observe(engine.observe(), version="phi-v5")
    v6 = observe(engine.observe(), version=LAYOUT_OBS_VERSION)
    assert V6 == features_of("phi-v5") + LAYOUT_FEATURES
    assert message_of(LAYOUT_OBS_VERSION) == "bid_report"
    np.testing.assert_array_equal(v6.features[:, :, : len(v5.features[0, 0])], v5.features)
    assert np.isfinite(v6.features).all()


def test_clumped_tasks_read_below_uniform_and_the_reading_is_unit_free():
    uniform = worlds.family_set("uniform", 10, 5, seed=3, capacity="tight")
    clustered = worlds.family_set("clustered", 10, 5, seed=3, capacity="tight")

    def clumping(p: Problem) -> float:
        obs = observe(CbbaEngine("warped").reset(p).observe(), version=LAYOUT_OBS_VERSION)
        return float(_column(obs, "task_clumping")[0, 0])

    low = [clumping(p) for p in clustered]
    high = [clumping(p) for p in uniform]
    assert max(low) < min(high)
    assert 0.8 < np.median(high) < 1.3  # Clark and Evans: about 1 on uniform tasks
    p = uniform[0]
    scaled = Problem(agents=p.agents * 1000.0, tasks=p.tasks * 1000.0, capacity=p.capacity)
    a = observe(CbbaEngine("warped").reset(p).observe(), version=LAYOUT_OBS_VERSION)
    b = observe(CbbaEngine("warped").reset(scaled).observe(), version=LAYOUT_OBS_VERSION)
    cols = [V6.index(name) for name in LAYOUT_FEATURES]
    np.testing.assert_allclose(a.features[:, :, cols], b.features[:, :, cols], rtol=1e-5)


def test_degenerate_layouts_read_zero_or_the_clip():
    one = Problem(agents=[[0, 0], [3, 3]], tasks=[[1, 1]], capacity=1)
    obs = observe(CbbaEngine("warped").reset(one).observe(), version=LAYOUT_OBS_VERSION)
    cols = [V6.index(name) for name in LAYOUT_FEATURES]
    np.testing.assert_array_equal(obs.features[:, :, cols], 0.0)
    # tasks on one line: the box has no area, so spacing gets its floor and readings clip
    line = Problem(agents=[[0, 1]], tasks=[[0, 0], [1, 0], [3, 0]], capacity=3)
    obs = observe(CbbaEngine("warped").reset(line).observe(), version=LAYOUT_OBS_VERSION)
    assert np.isfinite(obs.features).all()
    np.testing.assert_array_equal(_column(obs, "task_clumping"), 10.0)
