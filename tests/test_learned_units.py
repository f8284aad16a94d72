"""Learned bidders do not depend on the unit of length.

The bid constant ``C = 2 S + min(1, S)`` makes ``C / S`` equal ``2 + 1 / S``
on worlds of scale at least 1 and ``3`` below, so features that divided a bid
by ``S`` (``winning_bid``, ``margin``, ``warped_bid`` in ``phi-v1`` and
``phi-v2``) moved with the unit and a learned bidder's routes changed when
the same world was given in other units. ``phi-v3`` and ``phi-v4`` take the
margin off first: every feature, and every shipped model's routes, are the
same at any scale.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import mrta_opt
from mrta_opt import Problem, worlds
from mrta_opt.bidders import shipped_models
from mrta_opt.bidders.neural import (
    FEATURES,
    LEGACY_OBS_VERSIONS,
    OBS_VERSION,
    TEAM_OBS_VERSION,
    model_record,
    observe,
)
from mrta_opt.bidders.shipped import model_aliases
from mrta_opt.consensus import CbbaEngine

SHIPPED = sorted(set(shipped_models()) - set(model_aliases()))  # each model once
#: powers of ten and factors that are not powers of two (their products round)
FACTORS = (1e-9, 3.7e-7, 1e-3, 0.37, 3.3, 1e3, 7.1e5, 1e9)


def scaled(p: Problem, f: float) -> Problem:
    return Problem(p.agents * f, p.tasks * f, capacity=p.capacity)


def _features(p: Problem, version: str, rounds: int = 2) -> list[np.ndarray]:
    """The observation of every agent after each of the first rounds of warped CBBA."""
    engine = CbbaEngine("warped").reset(p)
    out = [observe(engine.observe(), version=version).features]
    for _ in range(rounds):
        engine.step()
        out.append(observe(engine.observe(), version=version).features)
    return out


@pytest.mark.parametrize("version", [OBS_VERSION, TEAM_OBS_VERSION])
def test_every_feature_is_the_same_in_any_unit(version):
    for seed, cap in ((1, "tight"), (2, "loose"), (3, None)):
        p = worlds.random_problem(4, 10, seed=seed, capacity=cap)
        base = _features(p, version)
        for f in FACTORS:
            for a, b in zip(base, _features(scaled(p, f), version)):
                np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-6, err_msg=f"scale {f:g}")


def test_bid_features_read_two_minus_the_insertion_cost():
    p = worlds.random_problem(3, 8, seed=4, capacity="tight")
    engine = CbbaEngine("warped").reset(p)
    obs = observe(engine.observe())
    s = engine.scale
    delta = engine.observe().delta / s
    np.testing.assert_allclose(obs.features[:, :, FEATURES.index("warped_bid")], 2 - delta, 1e-6)
    # nobody holds a task in round 1: the margin is the warped score less the margin too
    np.testing.assert_allclose(obs.features[:, :, FEATURES.index("margin")], 2 - delta, 1e-6)


@pytest.mark.parametrize("legacy", sorted(LEGACY_OBS_VERSIONS))
def test_legacy_versions_still_compute_their_unit_dependent_features(legacy):
    p = worlds.random_problem(4, 10, seed=1, capacity="tight")
    a, b = _features(p, legacy)[0], _features(scaled(p, 1e-9), legacy)[0]
    assert not np.allclose(a, b)  # why they were replaced
    new = _features(p, LEGACY_OBS_VERSIONS[legacy])[0]
    s = p.diagonal
    assert s > 1 and np.abs(a - new).max() <= 1.01 / s  # they differ by the margin 1 / S


def _world(seed: int) -> Problem:
    rng = np.random.default_rng(seed)
    n_a = int(rng.integers(2, 4))
    n_t = int(rng.integers(3, 9))
    cap = ("tight", "loose", None)[seed % 3]
    return worlds.random_problem(n_a, n_t, seed=seed, capacity=cap)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_models_read_a_unit_free_observation(name):
    assert model_record(shipped_models()[name])["obs_version"] not in LEGACY_OBS_VERSIONS


@pytest.mark.parametrize("name", SHIPPED)
@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), exponent=st.floats(-9.0, 9.0))
@example(seed=1, exponent=-9.0)
@example(seed=2, exponent=9.0)
@example(seed=5, exponent=-3.0)
def test_shipped_models_route_the_same_at_any_scale(name, seed, exponent):
    p = _world(seed)
    f = 10.0**exponent  # mostly not a power of two: the scaled coordinates round
    base = mrta_opt.solve(p, "cbba", bidder=name, improve="none")
    s = mrta_opt.solve(scaled(p, f), "cbba", bidder=name, improve="none")
    assert s.routes == base.routes, f"{name} at scale {f:g}"
    assert s.status == base.status
