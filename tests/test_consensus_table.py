"""The consensus table row by row, timestamps, release, and the complete-graph closed form."""

from __future__ import annotations

import numpy as np
import pytest

from mrta_opt import Problem
from mrta_opt.consensus import LEAVE, RESET, UPDATE, AgentState, outbids, table_action, table_case
from mrta_opt.consensus.phase2 import (
    exchange,
    exchange_complete,
    release_outbid,
    update_timestamps,
)

I, K, M, N = 0, 1, 2, 3  # noqa: E741 (receiver, sender, two third agents)
NONE = -1

# (row, z_kj, z_ij, y_kj, y_ij, {timestamps}, expected action)
# Timestamps not given are 0 for both agents; "km" means s_k[m] vs "im" s_i[m].
CASES = [
    (1, K, I, 5.0, 3.0, {}, UPDATE),
    (1, K, I, 3.0, 5.0, {}, LEAVE),
    (1, K, I, 4.0, 4.0, {}, LEAVE),  # tie: receiver 0 is the lower index
    (2, K, K, 1.0, 9.0, {}, UPDATE),
    (3, K, M, 1.0, 9.0, {"km": 2, "im": 1}, UPDATE),  # fresher about m
    (3, K, M, 9.0, 1.0, {}, UPDATE),  # higher bid
    (3, K, M, 1.0, 9.0, {"km": 1, "im": 2}, LEAVE),
    (4, K, NONE, 2.0, 0.0, {}, UPDATE),
    (5, I, I, 7.0, 3.0, {}, LEAVE),
    (6, I, K, 7.0, 3.0, {}, RESET),
    (7, I, M, 7.0, 3.0, {"km": 2, "im": 1}, RESET),
    (7, I, M, 7.0, 3.0, {"km": 1, "im": 2}, LEAVE),
    (8, I, NONE, 7.0, 0.0, {}, LEAVE),
    (9, M, I, 5.0, 3.0, {"km": 2, "im": 1}, UPDATE),
    (9, M, I, 3.0, 5.0, {"km": 2, "im": 1}, LEAVE),  # fresher but lower
    (9, M, I, 5.0, 3.0, {"km": 1, "im": 2}, LEAVE),  # higher but older
    (10, M, K, 1.0, 5.0, {"km": 2, "im": 1}, UPDATE),
    (10, M, K, 1.0, 5.0, {"km": 1, "im": 1}, RESET),
    (11, M, M, 1.0, 5.0, {"km": 2, "im": 1}, UPDATE),
    (11, M, M, 9.0, 5.0, {"km": 1, "im": 1}, LEAVE),
    (12, M, N, 1.0, 5.0, {"km": 2, "im": 1, "kn": 2, "in": 1}, UPDATE),  # fresher on both
    (12, M, N, 9.0, 5.0, {"km": 2, "im": 1, "kn": 1, "in": 1}, UPDATE),  # fresher on m, higher
    (12, M, N, 1.0, 5.0, {"km": 2, "im": 1, "kn": 1, "in": 1}, LEAVE),  # fresher on m, lower
    (12, M, N, 9.0, 5.0, {"km": 1, "im": 2, "kn": 2, "in": 1}, RESET),  # stale m, fresh n
    (12, M, N, 9.0, 5.0, {"km": 1, "im": 1, "kn": 2, "in": 1}, LEAVE),  # equal on m
    (13, M, NONE, 4.0, 0.0, {"km": 2, "im": 1}, UPDATE),
    (13, M, NONE, 4.0, 0.0, {"km": 1, "im": 1}, LEAVE),
    (14, NONE, I, 0.0, 4.0, {}, LEAVE),
    (15, NONE, K, 0.0, 4.0, {}, UPDATE),
    (16, NONE, M, 0.0, 4.0, {"km": 2, "im": 1}, UPDATE),
    (16, NONE, M, 0.0, 4.0, {"km": 1, "im": 2}, LEAVE),
    (17, NONE, NONE, 0.0, 0.0, {}, LEAVE),
]


def _receive(z_k, z_i, y_k, y_i, ts):
    """Run the engine's exchange: agent K sends one task's belief to agent I only."""
    state = AgentState.empty(Problem(np.zeros((4, 2)), [[1.0, 1.0]]))
    state.y[:, 0], state.z[:, 0] = 0.0, NONE
    state.y[K, 0], state.z[K, 0] = y_k, z_k
    state.y[I, 0], state.z[I, 0] = y_i, z_i
    for key, value in ts.items():
        who = K if key[0] == "k" else I
        state.s[who, {"m": M, "n": N}[key[1]]] = value
    delivered = np.zeros((4, 4), dtype=bool)
    delivered[I, K] = True
    neighbours = np.array([[K], [-1], [-1], [-1]])
    exchange(state, neighbours, delivered, now=10.0, eps=1e-9)
    return state.y[I, 0], state.z[I, 0]


@pytest.mark.parametrize(("row", "z_k", "z_i", "y_k", "y_i", "ts", "expected"), CASES)
def test_table_row(row, z_k, z_i, y_k, y_i, ts, expected):
    assert table_case(np.array(I), np.array(K), np.array(z_i), np.array(z_k)) == row
    got = _receive(z_k, z_i, y_k, y_i, ts)
    want = {UPDATE: (y_k, z_k), RESET: (0.0, NONE), LEAVE: (y_i, z_i)}[expected]
    assert got == pytest.approx(want)


def test_every_row_is_covered():
    assert {c[0] for c in CASES} == set(range(1, 18))


def test_table_action_matches_cases_vectorised():
    rows = np.array(CASES, dtype=object)
    z_k, z_i = rows[:, 1].astype(int), rows[:, 2].astype(int)
    y_k, y_i = rows[:, 3].astype(float), rows[:, 4].astype(float)

    def ts(key):
        return np.array([c[5].get(key, 0) for c in CASES], dtype=float)

    act = table_action(
        np.full(len(CASES), I), np.full(len(CASES), K), y_i, z_i, y_k, z_k,
        np.where(z_k == N, ts("kn"), ts("km")), np.where(z_k == N, ts("in"), ts("im")),
        np.where(z_i == M, ts("km"), ts("kn")), np.where(z_i == M, ts("im"), ts("in")),
    )  # fmt: skip
    assert act.tolist() == [c[6] for c in CASES]


def test_bid_ties_go_to_the_lower_agent_within_eps():
    y = np.array([5.0])
    assert outbids(y + 1e-12, np.array([1]), y, np.array([3]), eps=1e-9)
    assert not outbids(y + 1e-12, np.array([3]), y, np.array([1]), eps=1e-9)
    assert outbids(y + 1e-6, np.array([3]), y, np.array([1]), eps=1e-9)
    # Against no winner a bid must exceed eps.
    assert not outbids(np.array([1e-12]), np.array([0]), np.array([0.0]), np.array([-1]))
    # Sender with the lower index wins a tie in row 1 (receiver 2, sender 1).
    act = table_action(*map(np.array, (2, 1, 4.0, 2, 4.0, 1, 0.0, 0.0, 0.0, 0.0)))
    assert act == UPDATE


def test_timestamps_follow_neighbours():
    s = np.array([[0.0, 3.0, 1.0], [2.0, 0.0, 5.0], [0.0, 4.0, 0.0]])
    delivered = np.array([[False, True, False], [True, False, True], [False, True, False]])
    out = update_timestamps(s, delivered, now=7.0)
    assert out[0].tolist() == [7.0, 7.0, 5.0]  # from 1 directly; about 2 via 1's s_12 = 5
    assert out[2].tolist() == [2.0, 7.0, 7.0]  # about 0 via 1's s_10 = 2
    assert out[1].tolist() == [7.0, 7.0, 7.0]


def test_timestamps_update_after_conflict_resolution():
    # Line 0 - 1 - 2: receiver 0 hears only 1, who reports m = 2 as the winner
    # with fresher news about 2 than 0 has (row 11: update). Had 0 first
    # refreshed s_02 from its neighbours (to s_12 = 4), the test s_12 > s_02
    # would fail and 0 would keep the stale bid.
    state = AgentState.empty(Problem(np.zeros((3, 2)), [[1.0, 1.0]]))
    state.z[:, 0], state.y[:, 0] = 2, 5.0
    state.y[1, 0], state.s[1, 2], state.s[0, 2] = 6.0, 4.0, 2.0
    delivered = np.array([[False, True, False], [True, False, True], [False, True, False]])
    neighbours = np.array([[1, -1], [0, 2], [1, -1]])
    exchange(state, neighbours, delivered, now=9.0, eps=1e-9)
    assert (state.y[0, 0], state.z[0, 0]) == (6.0, 2)
    assert state.s[0].tolist() == [9.0, 9.0, 4.0]


def _bundle_state(reset):
    p = Problem([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], [[1, 0], [2, 0], [3, 0], [4, 0]])
    state = AgentState.empty(p)
    for t in (0, 1, 2, 3):
        state.y[0, t], state.z[0, t] = 10.0 - t, 0
        state.insert(p, np.array([0]), np.array([t]))
    state.y[0, 1], state.z[0, 1] = 20.0, 1  # outbid on the second task
    state.y[0, 2], state.z[0, 2] = 30.0, 2  # learned that agent 2 holds the third
    dropped = release_outbid(p, state, reset)
    return p, state, dropped


def test_release_after_first_outbid_task_keeps_learned_winners():
    p, state, dropped = _bundle_state("own")
    assert dropped.tolist() == [3, 0, 0]
    assert state.length[0] == 1 and state.bundle[0, :2].tolist() == [0, -1]
    assert state.path[0, :2].tolist() == [0, -1]
    assert (state.y[0, 1], state.z[0, 1]) == (20.0, 1)  # the outbid task keeps its winner
    assert (state.y[0, 2], state.z[0, 2]) == (30.0, 2)  # learned winner kept
    assert (state.y[0, 3], state.z[0, 3]) == (0.0, -1)  # own claim reset
    assert not state.in_bundle[0, 1:].any()
    assert state.route_len[0] == pytest.approx(p.route_cost(0, (0,)))


def test_release_all_resets_every_later_task():
    _, state, _ = _bundle_state("all")
    assert (state.y[0, 1], state.z[0, 1]) == (20.0, 1)
    assert (state.y[0, 2], state.z[0, 2]) == (0.0, -1)
    assert (state.y[0, 3], state.z[0, 3]) == (0.0, -1)


@pytest.mark.parametrize("infinite", [False, True])
@pytest.mark.parametrize("seed", range(30))
def test_complete_graph_closed_form_equals_sequential_table(seed, infinite):
    rng = np.random.default_rng(seed)
    n_a, n_t = int(rng.integers(2, 8)), int(rng.integers(1, 12))
    state = AgentState.empty(Problem(rng.uniform(0, 1, (n_a, 2)), rng.uniform(0, 1, (n_t, 2))))
    # Arbitrary beliefs, integer bids so that exact ties happen; none means y = 0.
    # With ``infinite``, bid 3 becomes +inf: a +inf claim is a claim (it used to
    # make the closed form reset the task) and equal infinities tie.
    state.z[:] = rng.integers(-1, n_a, size=(n_a, n_t))
    state.y[:] = np.where(state.z >= 0, rng.integers(1, 4, size=(n_a, n_t)), 0).astype(float)
    if infinite:
        state.y[state.y == 3.0] = np.inf
    state.s[:] = float(rng.integers(0, 5))  # complete graph: all timestamps equal
    general = state.copy()
    exchange_complete(state, now=7.0, eps=1e-9)
    neighbours = np.array([[k for k in range(n_a) if k != i] for i in range(n_a)])
    exchange(general, neighbours, ~np.eye(n_a, dtype=bool), now=7.0, eps=1e-9)
    np.testing.assert_array_equal(state.z, general.z)
    np.testing.assert_array_equal(state.y, general.y)
    np.testing.assert_array_equal(state.s, general.s)


def test_equal_infinite_bids_tie_to_the_lower_agent():
    inf = np.array([np.inf])
    assert outbids(inf, np.array([0]), inf, np.array([1]))[0]
    assert not outbids(inf, np.array([1]), inf, np.array([0]))[0]
    assert outbids(inf, np.array([1]), np.array([0.0]), np.array([-1]))[0]  # beats none
