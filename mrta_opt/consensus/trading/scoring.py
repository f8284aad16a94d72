"""Phase 3's pair evaluation: each pair's candidate moves scored on re-ordered routes.

Moves are evaluated on re-ordered routes: for each pair, the moves of the
:data:`REORDER_POOL` largest raw gains (the gain with the rest of both routes
kept in order) down to ``-REORDER_FLOOR`` mission-scale units are taken in
that order, and the first :data:`REORDER_CANDIDATES` of them that leave
distinct task sets are scored by their gain once both new routes are
re-ordered as in ``route`` (Held-Karp; a candidate with a new route longer
than :data:`REORDER_MAX_LEN` keeps its raw gain). The pair's move is the
candidate of the largest score (ties: the larger raw gain). Re-ordering never
lengthens a route, so the score is at least the raw gain, and a move of
slightly negative raw gain can turn improving. A move is taken only when its
score exceeds ``tol`` (``1e-9`` times the mission scale); the two new routes
are then re-ordered exactly as they were scored, so the pair's distance falls
by the score (by at least the raw gain where a route is longer). What this
scoring gains and costs is measured in ``docs/benchmarks.md`` (section "Phase
3: trading after consensus", "How the move set was chosen").

Both sides of a pair evaluate it lower agent first (:data:`PairKey`) and a
pair's result does not depend on the other pairs evaluated beside it, so
they compute bit-identical gains.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mrta_opt.consensus.trading.moves import (
    NO_MOVE,
    Move,
    MoveKind,
    apply_move,
    best_pair_moves,
    candidate_moves,
)
from mrta_opt.consensus.trading.reorder import HeldKarpMemo, reorder_route, route_cost
from mrta_opt.problem import Problem

__all__ = [
    "REORDER_CANDIDATES",
    "REORDER_FLOOR",
    "REORDER_MAX_LEN",
    "REORDER_POOL",
    "PairKey",
    "score_pairs",
]

# moves evaluated on re-ordered routes (see the module docstring; 0 turns it off):
REORDER_CANDIDATES = 3  # distinct candidate moves per pair
REORDER_POOL = 12  # ... taken from the 12 largest raw gains
# ... down to -0.05 mission-scale units: the scale the engine passes to Improver,
# Problem.diagonal (the diagonal of the mission area's bounding box)
REORDER_FLOOR = 0.05
REORDER_MAX_LEN = 7  # new routes longer than this keep their raw gain

PairKey = tuple[int, tuple[int, ...], int, tuple[int, ...]]
"""A pair and its routes, lower agent first: ``(a, route_a, b, route_b)``."""


def score_pairs(
    problem: Problem,
    keys: list[PairKey],
    dn: NDArray[np.float64],
    floor: float,
    tol: float,
    memo: HeldKarpMemo,
) -> list[Move]:
    """The move of each pair: its best candidate scored on re-ordered routes.

    Parameters
    ----------
    problem : Problem
        The world.
    keys : list of PairKey
        The pairs, each lower agent first.
    dn : ndarray
        :func:`~mrta_opt.consensus.trading.moves.node_distances` of the problem.
    floor : float
        ``-REORDER_FLOOR`` times the mission scale: candidates of a smaller
        raw gain are not taken.
    tol : float
        Re-ordering tolerance.
    memo : dict
        Held-Karp orders by ``(agent, set of tasks)``, kept between calls
        (it changes no result).

    Returns
    -------
    list of Move
        One per pair, its best candidate by that score; with
        :data:`REORDER_CANDIDATES` 0, the best raw move
        (:func:`~mrta_opt.consensus.trading.moves.best_pair_moves`).
    """
    lo = np.array([k[0] for k in keys], dtype=np.intp)
    hi = np.array([k[2] for k in keys], dtype=np.intp)
    rl, rh = [k[1] for k in keys], [k[3] for k in keys]
    if not REORDER_CANDIDATES:
        gain, kind, *where = best_pair_moves(problem, lo, hi, rl, rh)
        return [
            Move(float(gain[j]), MoveKind(int(kind[j])), *(int(c[j]) for c in where))
            for j in range(len(keys))
        ]
    cands = candidate_moves(problem, lo, hi, rl, rh, REORDER_POOL, dn, floor)
    return [_best_reordered(problem, k, c, floor, tol, memo) for k, c in zip(keys, cands)]


def _best_reordered(
    problem: Problem, pair: PairKey, cands: list[Move], floor: float, tol: float, memo: HeldKarpMemo
) -> Move:
    """The best of ``cands`` by its gain once both new routes are re-ordered.

    The first :data:`REORDER_CANDIDATES` candidates of distinct task sets
    (raw gain at least ``floor``) are scored; a new route longer than
    :data:`REORDER_MAX_LEN` keeps the raw gain. Returns the one of the
    largest score, with the score as its gain (``NO_MOVE`` without
    candidates).
    """
    a, ra, b, rb = pair
    if not cands:
        return NO_MOVE
    base = route_cost(problem, a, ra) + route_cost(problem, b, rb)
    seen: set[tuple[frozenset[int], frozenset[int]]] = set()
    best: Move | None = None
    for mv in cands:
        if mv.gain < floor:
            break
        na, nb = apply_move(ra, rb, *mv[1:])
        sk = (frozenset(na), frozenset(nb))
        if sk in seen:
            continue
        seen.add(sk)
        if max(len(na), len(nb)) > REORDER_MAX_LEN:
            g = mv.gain  # long routes: the raw gain
        else:
            na = reorder_route(problem, a, na, tol, memo)
            nb = reorder_route(problem, b, nb, tol, memo)
            g = base - route_cost(problem, a, na) - route_cost(problem, b, nb)
        if best is None or g > best.gain:
            best = mv._replace(gain=g)
        if len(seen) >= REORDER_CANDIDATES:
            break
    return best if best is not None else cands[0]
