"""The shaped team reward: ``r = w_D r_D + w_C r_C + w_A r_A``, each term in [-1, 1].

After every consensus round ``t`` the trainer (which knows the MILP optimum)
measures the team's allocation:

- ``eta(t) = D* / D(t)``, where ``D(t)`` is the cost of the valid allocation
  the engine would return if stopped now (conflicts resolved, unclaimed tasks
  inserted cheapest-first: :func:`mrta_opt.consensus.final_routes`);
- ``coverage(t)``: the share of tasks held by exactly one bundle;
- ``agreement(t)``: the share of tasks held by exactly one bundle, that of
  the agent the optimal allocation gives them to.

Each reward term is the change of one measure over the round, so it lies in
[-1, 1] and the episode's terms telescope: with ``gamma = 1`` the return is
the final measures minus the initial ones, and the initial ones (before any
bid) do not depend on the policy. The weights are non-negative and sum to 1,
so ``r`` lies in [-1, 1] too.

The objective (``TrainConfig.objective``) says which allocation the episode
is judged on:

- ``"consensus"``: the reward above, round by round; the allocation judged
  is the one consensus returns (``solve(p, "cbba", improve="none")``).
- ``"trade"``: the same per-round terms, plus a terminal term on the last
  round, ``w_D (eta_trade - eta_T)``, where ``eta_T`` is the eta after the
  last consensus round and ``eta_trade`` the eta after Phase 3 has run on
  the same engine (``CbbaEngine(improve="trade")``, what ``solve(p, "cbba")``
  returns by default). The distance terms then telescope to
  ``w_D (eta_trade - eta_0)``: the episode is judged on the allocation after
  trade, while the coverage and agreement terms still shape the rounds.
  The last round's reward is ``w_D (eta_trade - eta_{T-1}) + w_C r_C + w_A r_A``,
  still in [-1, 1].
- ``"trade-terminal"``: no per-round reward; the last round's reward is
  ``eta_trade - eta_0`` (``eta_0``, before any bid, does not depend on the
  policy), so the return is the eta after trade alone.
- ``"margin"``: no per-round reward; the last consensus round's reward is
  ``tanh((eta_T - eta_warped) / MARGIN_SCALE)``, where ``eta_warped`` is the
  eta warped CBBA reaches on the same world (bids alone, a constant of the
  world). The return saturates a few points either side of warped, so a
  world counts by whether it beats warped more than by how far: the share
  of worlds won, which a median paired difference asks about, rather than
  the mean gain, which a few worlds of large gain can carry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mrta_opt.consensus import AgentState, final_routes
from mrta_opt.problem import Problem

__all__ = [
    "MARGIN_SCALE",
    "OBJECTIVES",
    "TRADE_OBJECTIVES",
    "Measures",
    "RewardWeights",
    "final_reward",
    "margin_reward",
    "measure",
    "optimality",
    "reward",
]

#: what an episode is judged on (see the module docstring)
OBJECTIVES = ("consensus", "trade", "trade-terminal", "margin")
#: the objectives that judge the allocation after Phase 3 (engines with ``improve="trade"``)
TRADE_OBJECTIVES = ("trade", "trade-terminal")
#: the eta difference against warped CBBA at which the ``"margin"`` reward is tanh(1) ~ 0.76
MARGIN_SCALE = 0.02


@dataclass(frozen=True)
class Measures:
    """What the trainer measures after a round (all in [0, 1])."""

    eta: float
    coverage: float
    agreement: float


@dataclass(frozen=True)
class RewardWeights:
    """``w_D``, ``w_C``, ``w_A``: non-negative, summing to 1."""

    distance: float = 0.8
    coverage: float = 0.05
    agreement: float = 0.15

    def __post_init__(self) -> None:
        w = (self.distance, self.coverage, self.agreement)
        if min(w) < 0 or abs(sum(w) - 1.0) > 1e-9:
            raise ValueError(f"reward weights must be >= 0 and sum to 1, got {w}")


def optimality(cost: float, optimum: float) -> float:
    """``eta = D* / D`` as a fraction, capped at 1 (a zero-cost allocation counts as 1).

    The same ratio as :meth:`mrta_opt.Solution.percent_optimality` (which is
    in percent and uncapped); the cap only absorbs float noise, since ``D*``
    is a proven optimum. The reward and the held-out evaluation both use it.
    """
    return 1.0 if cost <= 0 else min(1.0, optimum / cost)


def measure(
    problem: Problem, state: AgentState, optimum: float, owner: np.ndarray
) -> Measures:
    """``eta``, coverage and agreement of the engine state ``state``."""
    n_t = problem.n_tasks
    if n_t == 0:
        return Measures(1.0, 1.0, 1.0)
    routes, _ = final_routes(problem, state)
    eta = optimality(problem.total_cost(routes), optimum)
    count = state.in_bundle.sum(axis=0)
    single = count == 1
    holder = np.argmax(state.in_bundle, axis=0)
    return Measures(
        eta=float(eta),
        coverage=float(single.mean()),
        agreement=float((single & (holder == owner)).mean()),
    )


def reward(
    before: Measures, after: Measures, weights: RewardWeights
) -> tuple[float, float, float, float]:
    """The round's reward and its three terms ``(r, r_D, r_C, r_A)``."""
    r_d = after.eta - before.eta
    r_c = after.coverage - before.coverage
    r_a = after.agreement - before.agreement
    r = weights.distance * r_d + weights.coverage * r_c + weights.agreement * r_a
    return r, r_d, r_c, r_a


def margin_reward(eta: float, warped_eta: float) -> float:
    """The ``"margin"`` objective's last-round reward: ``tanh((eta - warped_eta) / MARGIN_SCALE)``.

    Both are fractions (:func:`optimality`); equal etas give exactly 0.
    """
    return math.tanh((eta - warped_eta) / MARGIN_SCALE)


def final_reward(
    objective: str,
    round_reward: float,
    weights: RewardWeights,
    *,
    eta_initial: float,
    eta_consensus: float,
    eta_trade: float,
) -> float:
    """The reward of an episode's last round under a trade objective (see the module docstring).

    Parameters
    ----------
    objective : {"consensus", "trade", "trade-terminal"}
        (``"margin"`` is paid by :func:`margin_reward`.)
    round_reward : float
        The round's own reward (:func:`reward`).
    weights : RewardWeights
    eta_initial, eta_consensus, eta_trade : float
        eta before any bid, after the last consensus round and after Phase 3.
    """
    if objective == "consensus":
        return round_reward
    if objective == "trade":
        return round_reward + weights.distance * (eta_trade - eta_consensus)
    if objective == "trade-terminal":
        return eta_trade - eta_initial
    raise ValueError(f"unknown objective {objective!r}; known: {', '.join(OBJECTIVES)}")
