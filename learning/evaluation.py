"""Held-out evaluation: the deterministic bidder against warped CBBA, by (size, capacity) group.

Every world is run once on one engine with Phase 3 (``CbbaEngine(improve="trade")``,
what ``solve(p, "cbba")`` runs by default): the allocation after consensus is
the *bids alone* figure, the allocation after Phase 3 the *bids + trade* one.
Warped CBBA runs on the same worlds (once per run: it is deterministic), so
each world gives a paired difference in eta points, learned minus warped.

Worlds are grouped by swarm size and capacity (``"5-loose"``, ``"10-tight"``;
tight is a binding ``L_t``), the axes a bidder must do no harm on. An
evaluation row holds the overall figures, each group's median paired
difference (``delta/<group>``, ``delta_trade/<group>``) and the worst group's
(``worst_delta``, ``worst_delta_trade``); :func:`selection_score` turns a row
into the score that keeps ``best.pt``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from learning.data import TrainingWorld
from learning.rewards import optimality
from mrta_opt.bidders import Bidder
from mrta_opt.bidders.neural import OBS_VERSION, NeuralBidder
from mrta_opt.consensus import CbbaEngine

__all__ = [
    "EVAL_FIELDS",
    "WorldRuns",
    "eval_fields",
    "evaluate",
    "is_family_group",
    "paired_deltas",
    "paired_stats",
    "pick_eval_worlds",
    "run_bidder",
    "selection_score",
    "world_group",
]

#: the columns of ``eval.csv`` every run has (the per-group columns follow them)
EVAL_FIELDS = (
    "update", "mean_eta", "median_eta", "p10_eta", "p95_rounds", "not_converged",
    "mean_eta_trade", "median_eta_trade", "p10_eta_trade", "mean_delta", "mean_delta_trade",
    "worst_delta", "worst_delta_trade", "worst_group", "worst_group_trade", "score",
)  # fmt: skip


def world_group(world: TrainingWorld) -> str:
    """``"<n_agents>-tight"`` (a binding capacity) or ``"<n_agents>-loose"``, followed by
    ``"-<family>"`` for a layout other than the paper's uniform square
    (``"20-tight-clustered"``)."""
    p = world.problem
    label = f"{p.n_agents}-{'tight' if p.capacity_binding else 'loose'}"
    return label if world.family == "uniform" else f"{label}-{world.family}"


def is_family_group(label: str) -> bool:
    """Whether a :func:`world_group` label is of a layout other than the uniform square."""
    return label.count("-") >= 2


def _group_order(label: str) -> tuple[int, str]:
    size, capacity = label.split("-", 1)
    return int(size), capacity


def eval_fields(groups: Sequence[str]) -> tuple[str, ...]:
    """The columns of ``eval.csv`` for a run whose held-out worlds fall in ``groups``."""
    ordered = sorted(set(groups), key=_group_order)
    return (*EVAL_FIELDS, *(f"delta/{g}" for g in ordered),
            *(f"delta_trade/{g}" for g in ordered))  # fmt: skip


def pick_eval_worlds(
    held: Sequence[TrainingWorld], n: int, seed: int = 12345
) -> list[TrainingWorld]:
    """``n`` held-out worlds shared equally among the groups (a small group gives all it has).

    Within a group the worlds are a seeded random choice; the result keeps the
    held-out order.
    """
    rng = np.random.default_rng(seed)
    by_group: dict[str, list[int]] = {}
    for i, w in enumerate(held):
        by_group.setdefault(world_group(w), []).append(i)
    order = {g: list(rng.permutation(ix)) for g, ix in sorted(by_group.items())}
    chosen: list[int] = []
    while len(chosen) < min(n, len(held)):
        for ix in order.values():  # one per group per pass: equal shares
            if ix and len(chosen) < n:
                chosen.append(int(ix.pop(0)))
    return [held[i] for i in sorted(chosen)]


@dataclass(frozen=True)
class WorldRuns:
    """One bidder on a list of worlds: per world, eta in percent after consensus
    (``eta``) and after Phase 3 (``eta_trade``), consensus ``rounds`` and
    whether consensus ``converged``."""

    eta: NDArray[np.float64]
    eta_trade: NDArray[np.float64]
    rounds: NDArray[np.intp]
    converged: NDArray[np.bool_]


def run_bidder(
    bidder: str | Bidder, worlds: Sequence[TrainingWorld], max_iterations: int = 100
) -> WorldRuns:
    """Run ``bidder`` on every world, through Phase 3 on the same engine.

    Exactly ``solve(p, "cbba", bidder=bidder, improve="trade")``; the
    allocation before Phase 3 is that of ``improve="none"``.
    """
    engine = CbbaEngine(bidder, improve="trade")
    eta, eta_trade, rounds, converged = [], [], [], []
    for w in worlds:
        res = engine.reset(w.problem).run(max_iterations)
        eta.append(optimality(res.info["cost_before_improve"], w.optimum))
        eta_trade.append(optimality(w.problem.total_cost(res.routes), w.optimum))
        rounds.append(res.info["consensus_rounds"])
        converged.append(res.info["converged"])
    return WorldRuns(np.array(eta) * 100, np.array(eta_trade) * 100,
                     np.array(rounds, dtype=np.intp), np.array(converged, dtype=bool))  # fmt: skip


def paired_deltas(
    learned: NDArray[np.float64], warped: NDArray[np.float64], groups: list[str], suffix: str
) -> dict[str, Any]:
    """The paired differences ``learned - warped`` (eta points) of one figure: their
    mean, each group's median (``delta<suffix>/<group>``) and the worst group.

    Parameters
    ----------
    learned, warped : ndarray, shape (n_worlds,)
        eta in percent, world by world.
    groups : list of str
        Each world's group (:func:`world_group`).
    suffix : str
        ``""`` (bids alone) or ``"_trade"``, appended to the keys.
    """
    delta = learned - warped
    row: dict[str, Any] = {f"mean_delta{suffix}": float(delta.mean())}
    medians = {}
    for g in sorted(set(groups), key=_group_order):
        mask = np.array([x == g for x in groups])
        medians[g] = float(np.median(delta[mask]))
        row[f"delta{suffix}/{g}"] = medians[g]
    worst = min(medians, key=lambda g: (medians[g], _group_order(g)))
    row[f"worst_delta{suffix}"] = medians[worst]
    row[f"worst_group{suffix}"] = worst
    return row


def evaluate(
    net: Any,
    worlds: list[TrainingWorld],
    *,
    residual: bool = True,
    warp: bool = True,
    obs_version: str = OBS_VERSION,
    reference: WorldRuns | None = None,
) -> dict[str, Any]:
    """The deterministic bidder (what ships) on ``worlds``: eta, bids alone and with trade.

    Runs the real :class:`~mrta_opt.bidders.neural.NeuralBidder` inside the
    engine, exactly as ``solve(p, "cbba", bidder=...)`` does. With
    ``reference`` (warped CBBA on the same worlds, :func:`run_bidder`) the row
    also holds the paired differences, overall and per group.
    """
    bidder = NeuralBidder(net, residual=residual, warp=warp, obs_version=obs_version)
    runs = run_bidder(bidder, worlds)
    e, t = runs.eta, runs.eta_trade
    row: dict[str, Any] = {
        "mean_eta": float(e.mean()),
        "median_eta": float(np.median(e)),
        "p10_eta": float(np.percentile(e, 10)),
        "p95_rounds": float(np.percentile(runs.rounds, 95)),
        "not_converged": float((~runs.converged).sum()),
        "mean_eta_trade": float(t.mean()),
        "median_eta_trade": float(np.median(t)),
        "p10_eta_trade": float(np.percentile(t, 10)),
    }
    if reference is not None:
        groups = [world_group(w) for w in worlds]
        row.update(paired_deltas(e, reference.eta, groups, ""))
        row.update(paired_deltas(t, reference.eta_trade, groups, "_trade"))
    return row


def selection_score(row: dict[str, Any], selection: str, select_on: str) -> tuple[float, float]:
    """The score of an evaluation row under a selection rule (higher is better).

    Parameters
    ----------
    row : dict
        An evaluation row (:func:`evaluate` with a reference), or a row read
        back from ``eval.csv``.
    selection : {"mean", "worst_group"}
        ``"mean"``: ``(mean eta, 0)``. ``"worst_group"``: ``(the worst group's
        median paired difference against warped, the mean paired difference)``,
        compared in that order.
    select_on : {"bids", "trade"}
        Bids alone, or bids followed by Phase-3 trade.
    """
    suffix = "_trade" if select_on == "trade" else ""
    if selection == "mean":
        return float(row[f"mean_eta{suffix}"]), 0.0
    if selection == "worst_group":
        return float(row[f"worst_delta{suffix}"]), float(row[f"mean_delta{suffix}"])
    raise ValueError(f"unknown selection {selection!r}; known: mean, worst_group")


def paired_stats(learned: ArrayLike, warped: ArrayLike) -> dict[str, float]:
    """Paired statistics of ``learned - warped`` over worlds (both eta in percent).

    Returns ``median`` and ``p10`` of the differences (eta points), ``within_1pct``
    (the share of worlds where the learned cost is at most 1 % above warped's,
    ``eta_l >= eta_w / 1.01``) and ``p_worse``, the one-sided Wilcoxon
    signed-rank p-value for "learned worse than warped" (zero differences
    dropped; 1.0 when every difference is zero).
    """
    from scipy.stats import wilcoxon

    a, b = np.asarray(learned, dtype=float), np.asarray(warped, dtype=float)
    d = a - b
    p_worse = 1.0
    if np.any(d != 0):
        p_worse = float(wilcoxon(a, b, alternative="less").pvalue)
    return {
        "median": float(np.median(d)),
        "p10": float(np.percentile(d, 10)),
        "within_1pct": float(np.mean(a >= b / 1.01 - 1e-9)),
        "p_worse": p_worse,
    }
