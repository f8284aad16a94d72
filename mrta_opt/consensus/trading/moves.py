"""The pair move set of Phase 3: the moves between the routes of two neighbours.

Move set (between the routes of two neighbours ``i`` and ``k``)
----------------------------------------------------------------
Every move uses only the two routes and the two starts (the pair exchanged
them), and keeps each route within ``L_t`` tasks:

- **relocate**: a task leaves one route and is inserted where it adds least
  into the other;
- **segment relocation**: 2 or 3 consecutive tasks leave one route and enter
  the other as a block, either way round, at any position;
- **swap**: one task of each route trade places;
- **SWAP\\***: one task of each route leaves it and enters the other route
  where it adds least (Vidal's SWAP*: the three cheapest
  insertion positions of every task into the whole partner route are enough,
  because removing the partner's task changes only the two positions beside
  it; here prefix and suffix minima over the positions do the same);
- **cross-exchange**: segments of 1-2 tasks of each route trade places
  (lengths (1, 2), (2, 1), (2, 2); (1, 1) is the swap);
- **2-opt\\***: the routes exchange their tails after a cut in each
  (``P[:a] + Q[b:]`` and ``Q[:b] + P[a:]``), which includes handing a whole
  tail to the other agent; as the routes are open, either received tail may
  also be taken reversed (it then starts at the other route's last task).

Both sides of a pair evaluate it in the same canonical order (lower agent
first), by a computation that does not depend on which other pairs are
evaluated beside it, so they compute bit-identical gains.
:func:`best_pair_moves` evaluates the whole move set for many pairs at once
with numpy (pairs grouped by route length), :func:`candidate_moves` lists the
best few of each pair, :func:`apply_move` applies one; :class:`MoveKind`
names the kinds.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from mrta_opt.consensus.trading.reorder import Route
from mrta_opt.problem import Problem

__all__ = [
    "MOVE_KINDS",
    "NO_MOVE",
    "Move",
    "MoveKind",
    "apply_move",
    "best_pair_moves",
    "candidate_moves",
    "node_distances",
]


class MoveKind(IntEnum):
    """The kinds of the pair move set, and what a move's ``x, y, u, v`` mean.

    ``p`` is the lower agent's route, ``q`` the other's (see :func:`apply_move`).
    """

    RELOCATE_PQ = 0  # p[x] moves into q at position y
    RELOCATE_QP = 1  # q[x] moves into p at position y
    SWAP = 2  # p[x] and q[y] trade places
    TAILS = 3  # 2-opt*: the tails after cuts x in p and y in q are exchanged
    SWAP_STAR = 4  # p[x] enters q without q[y] at u, q[y] enters p without p[x] at v
    SEGMENT_PQ = 5  # p[x : x+u] (reversed when v) moves into q at y
    SEGMENT_QP = 6  # q[x : x+u] (reversed when v) moves into p at y
    CROSS = 7  # cross-exchange: p[x : x+u] and q[y : y+v] trade places
    TAILS_REVERSED = 8  # as TAILS; the tail p receives reversed when u, q's when v

    @property
    def label(self) -> str:
        """The family's name (both directions share one), as in :data:`MOVE_KINDS`."""
        return _LABELS[self]


_LABELS = {
    MoveKind.RELOCATE_PQ: "relocate",
    MoveKind.RELOCATE_QP: "relocate",
    MoveKind.SWAP: "swap",
    MoveKind.TAILS: "tails",
    MoveKind.SWAP_STAR: "swap*",
    MoveKind.SEGMENT_PQ: "segment",
    MoveKind.SEGMENT_QP: "segment",
    MoveKind.CROSS: "cross",
    MoveKind.TAILS_REVERSED: "tails-reversed",
}
MOVE_KINDS: tuple[str, ...] = tuple(k.label for k in MoveKind)
"""The family name of each :class:`MoveKind`, by value (``TradeRecord.kind``)."""


class Move(NamedTuple):
    """One move of the pair move set and its gain (see :func:`apply_move`)."""

    gain: float
    kind: MoveKind
    x: int
    y: int
    u: int = 0
    v: int = 0


NO_MOVE = Move(-np.inf, MoveKind.RELOCATE_PQ, 0, 0)
"""What a pair without a candidate move gets."""

Agents = NDArray[np.intp]
Routes = Sequence[Sequence[int]]

# The gain grids of a pair, in tie order: (kind, u, v). SWAP*'s u, v are
# found per move (where each task goes); for segments u is the length, v the
# direction, for the other kinds as in apply_move.
_SLOTS: tuple[tuple[MoveKind, int, int], ...] = (
    (MoveKind.RELOCATE_PQ, 0, 0),
    (MoveKind.RELOCATE_QP, 0, 0),
    (MoveKind.SWAP, 0, 0),
    (MoveKind.TAILS, 0, 0),
    (MoveKind.SWAP_STAR, 0, 0),
    *((MoveKind.SEGMENT_PQ, n, rev) for n in (2, 3) for rev in (0, 1)),
    *((MoveKind.SEGMENT_QP, n, rev) for n in (2, 3) for rev in (0, 1)),
    (MoveKind.CROSS, 1, 2),
    (MoveKind.CROSS, 2, 1),
    (MoveKind.CROSS, 2, 2),
    (MoveKind.TAILS_REVERSED, 1, 1),
    (MoveKind.TAILS_REVERSED, 1, 0),
    (MoveKind.TAILS_REVERSED, 0, 1),
)
_SLOT_KIND = np.array([s[0] for s in _SLOTS], dtype=np.intp)
_SLOT_U = np.array([s[1] for s in _SLOTS], dtype=np.intp)
_SLOT_V = np.array([s[2] for s in _SLOTS], dtype=np.intp)
_WIDTHS = np.array([4, 6, 8, 11, 16, 23, 32, 45, 64, 90, 128])


def node_distances(problem: Problem) -> NDArray[np.float64]:
    """Distances from every node (agents ``0..n_a-1``, then tasks) to every task."""
    return np.vstack([problem.agent_task_dist, problem.task_task_dist])


def best_pair_moves(
    problem: Problem, lo: Agents, hi: Agents, routes_lo: Routes, routes_hi: Routes
) -> tuple[NDArray[np.float64], NDArray[np.intp], ...]:
    """Best move of the move set for each pair ``(lo[e], hi[e])``.

    Parameters
    ----------
    problem : Problem
        The world.
    lo, hi : ndarray of int, shape (n_pairs,)
        The two agents of each pair (``lo``'s route is ``p`` of :func:`apply_move`).
    routes_lo, routes_hi : sequence of sequence of int
        Their routes.

    Returns
    -------
    (gain, kind, x, y, u, v) : tuple of ndarray, shape (n_pairs,)
        The decrease of the pair's total distance (``-inf`` when no move is
        possible) and the move (see :func:`apply_move`; ``kind`` holds
        :class:`MoveKind` values). Ties go to the first move in the order of
        :class:`MoveKind` (segment relocation by length 2, 3 and forward
        before reversed, cross-exchange by lengths (1, 2), (2, 1), (2, 2),
        reversed tails both, ``p``'s, ``q``'s), then by ``x``, then ``y``. A
        pair's result does not depend on the other pairs of the call.
    """
    n_e = len(lo)
    out = (np.full(n_e, -np.inf), *(np.zeros(n_e, dtype=np.intp) for _ in range(5)))
    for sel, grid in _grouped_pair_moves(problem, (lo, hi, routes_lo, routes_hi), None):
        for o, r in zip(out, grid.best()):
            o[sel] = r
    return out


def candidate_moves(
    problem: Problem,
    lo: Agents,
    hi: Agents,
    routes_lo: Routes,
    routes_hi: Routes,
    top: int,
    dn: NDArray[np.float64] | None = None,
    floor: float = -np.inf,
) -> list[list[Move]]:
    """The ``top`` moves of largest raw gain (at least ``floor``) of each pair, best first.

    Parameters
    ----------
    problem, lo, hi, routes_lo, routes_hi
        As in :func:`best_pair_moves`.
    top : int
        How many moves per pair at most.
    dn : ndarray, optional
        :func:`node_distances` of the problem (computed when omitted).
    floor : float
        Moves of a smaller raw gain are left out.

    Returns
    -------
    list of list of Move
        Per pair, its moves by decreasing gain, ties in the order of
        :func:`best_pair_moves`, whose best is the first of each list (when
        its gain reaches ``floor``).
    """
    out: list[list[Move]] = [[] for _ in lo]
    for sel, grid in _grouped_pair_moves(problem, (lo, hi, routes_lo, routes_hi), dn):
        for e, c in zip(sel, grid.top(top, floor)):
            out[e] = c
    return out


def apply_move(
    p: tuple[int, ...] | Route,
    q: tuple[int, ...] | Route,
    kind: int,
    x: int,
    y: int,
    u: int = 0,
    v: int = 0,
) -> tuple[Route, Route]:
    """The two routes after move ``(kind, x, y, u, v)`` of :func:`best_pair_moves`.

    Parameters
    ----------
    p, q : sequence of int
        The routes of the lower and the higher agent of the pair.
    kind : MoveKind or int
        What the move does with ``x, y, u, v`` (see :class:`MoveKind`).
    x, y, u, v : int
        The move's positions and lengths.

    Returns
    -------
    (list of int, list of int)
        The new ``p`` and ``q``.
    """
    p, q = list(p), list(q)
    if kind == MoveKind.RELOCATE_PQ:
        q.insert(y, p.pop(x))
    elif kind == MoveKind.RELOCATE_QP:
        p.insert(y, q.pop(x))
    elif kind == MoveKind.SWAP:
        p[x], q[y] = q[y], p[x]
    elif kind == MoveKind.TAILS:
        p, q = p[:x] + q[y:], q[:y] + p[x:]
    elif kind == MoveKind.SWAP_STAR:
        tp, tq = p.pop(x), q.pop(y)
        q.insert(u, tp)
        p.insert(v, tq)
    elif kind in (MoveKind.SEGMENT_PQ, MoveKind.SEGMENT_QP):
        src, dst = (p, q) if kind == MoveKind.SEGMENT_PQ else (q, p)
        seg = src[x : x + u]
        del src[x : x + u]
        dst[y:y] = seg[::-1] if v else seg
    elif kind == MoveKind.CROSS:
        p, q = p[:x] + q[y : y + v] + p[x + u :], q[:y] + p[x : x + u] + q[y + v :]
    elif kind == MoveKind.TAILS_REVERSED:
        p, q = p[:x] + (q[y:][::-1] if u else q[y:]), q[:y] + (p[x:][::-1] if v else p[x:])
    else:
        raise ValueError(f"unknown move kind {kind}")
    return p, q


# -- the gains of every move, vectorised over pairs ------------------------------------
@dataclass
class _Side:
    """Per-position quantities of one route of each pair, padded to width ``W``.

    ``R``: tasks (0 in padding); ``pn``: node before each position (the agent,
    or ``n_agents + task``); ``leg[q]``: length of the edge into position ``q``
    (0 past the end); ``save[l][q]``: decrease of the route's length when its
    segment ``q .. q+l-1`` is cut out and the gap bridged (``-inf`` where the
    segment does not fit); ``bridge1[q]``: the bridge over position ``q``.
    """

    R: NDArray[np.intp]
    pn: NDArray[np.intp]
    ln: NDArray[np.intp]
    leg: NDArray[np.float64]
    bridge1: NDArray[np.float64]
    save: dict[int, NDArray[np.float64]]


def _side(routes: Routes, start: Agents, W: int, dn: NDArray[np.float64], n_a: int) -> _Side:
    n_e = len(routes)
    R = np.zeros((n_e, W), dtype=np.intp)
    for e, r in enumerate(routes):
        R[e, : len(r)] = r
    ln = np.array([len(r) for r in routes], dtype=np.intp)
    pos = np.arange(W)
    pn = np.empty((n_e, W), dtype=np.intp)
    pn[:, 0] = start
    pn[:, 1:] = n_a + R[:, :-1]
    leg = np.where(pos[None] < ln[:, None], dn[pn, R], 0.0)
    save, bridge = {}, {}
    for seg in (1, 2, 3):
        nxt = np.zeros_like(R)
        nxt[:, :-seg] = R[:, seg:]
        leg_after = np.zeros_like(leg)
        leg_after[:, :-seg] = leg[:, seg:]
        bridge[seg] = np.where(pos[None] + seg < ln[:, None], dn[pn, nxt], 0.0)
        fits = pos[None] + seg <= ln[:, None]
        save[seg] = np.where(fits, leg + leg_after - bridge[seg], -np.inf)
    return _Side(R, pn, ln, leg, bridge[1], save)


def _insert_without(
    ins: NDArray[np.float64],
    into: NDArray[np.float64],
    dd: NDArray[np.float64],
    D: _Side,
    w: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Cheapest insertion of each source task ``s`` into ``D`` with ``D[r]`` removed.

    ``ins[e, s, p]``: cost of inserting ``s`` into the whole ``D`` at position
    ``p`` (``inf`` where impossible). Removing ``D[r]`` changes only positions
    ``r`` and ``r + 1``, which merge into the gap ``r``; every other position
    costs what it did (Vidal's SWAP* precomputation). So the answer is the
    gap or the cheapest position before ``r`` or after ``r + 1`` (prefix and
    suffix minima). Returns the cost ``[e, s, r]`` and the gap's cost.
    """
    n_e, n_s = ins.shape[:2]
    pre = np.full((n_e, n_s, w), np.inf)  # pre[r] = min(ins[:r])
    pre[:, :, 1:] = np.minimum.accumulate(ins[:, :, : w - 1], axis=2)
    suf = np.full((n_e, n_s, w + 2), np.inf)  # suf[r] = min(ins[r:])
    suf[:, :, :w] = np.minimum.accumulate(ins[:, :, ::-1], axis=2)[:, :, ::-1]
    has_next = np.arange(w)[None] + 1 < D.ln[:, None]  # (e, r)
    gap = into[:, :n_s, :w] + np.where(
        has_next[:, None, :], dd[:, :n_s, 1 : w + 1] - D.bridge1[:, None, :w], 0.0
    )
    return np.minimum(gap, np.minimum(pre, suf[:, :, 2:])), gap


def _insert_position(ins_row: NDArray[np.float64], gap: float, r: int) -> int:
    """Where :func:`_insert_without`'s cost is reached, in the route without ``D[r]``."""
    rest = ins_row.copy()
    rest[r : r + 2] = np.inf
    p = int(np.argmin(rest))
    if gap <= rest[p]:
        return r
    return p if p < r else p - 1


@dataclass
class _Grid:
    """The gain of every move of one group of pairs, and how to read a move off it.

    ``gains[e, f]``: with ``slot, x, y = f // (w * w), f // w % w, f % w``,
    the gain of the move ``_SLOTS[slot]`` at ``(x, y)`` for pair ``e``
    (``-inf`` where it does not fit). The flat order is the tie order.
    ``ins_*`` and ``gap_*``: SWAP*'s insertion costs (:func:`_insert_without`).
    """

    gains: NDArray[np.float64]
    w: int
    ins_pq: NDArray[np.float64]
    gap_pq: NDArray[np.float64]
    ins_qp: NDArray[np.float64]
    gap_qp: NDArray[np.float64]

    def _swap_star_where(self, e: int, x: int, y: int) -> tuple[int, int]:
        """SWAP*'s ``u, v``: where ``p[x]`` enters ``q - q[y]`` and ``q[y]`` enters ``p - p[x]``."""
        u = _insert_position(self.ins_pq[e, x], self.gap_pq[e, x, y], y)
        v = _insert_position(self.ins_qp[e, y], self.gap_qp[e, y, x], x)
        return u, v

    def best(self) -> tuple[NDArray[np.float64], NDArray[np.intp], ...]:
        """``(gain, kind, x, y, u, v)`` of each pair's best move (see :func:`best_pair_moves`)."""
        n_e, w = len(self.gains), self.w
        flat = np.argmax(self.gains, axis=1)
        gain = self.gains[np.arange(n_e), flat]
        slot, rest = np.divmod(flat, w * w)
        x, y = np.divmod(rest, w)
        kind, u, v = _SLOT_KIND[slot], _SLOT_U[slot], _SLOT_V[slot]
        for e in np.nonzero(kind == MoveKind.SWAP_STAR)[0]:
            u[e], v[e] = self._swap_star_where(e, x[e], y[e])
        return gain, kind, x, y, u, v

    def top(self, top: int, floor: float) -> list[list[Move]]:
        """Each pair's ``top`` moves of largest gain, at least ``floor``, best first.

        A stable sort: equal gains by slot, then ``x``, then ``y``, whatever
        the width, as in :meth:`best`.
        """
        w = self.w
        cands: list[list[Move]] = [[] for _ in range(len(self.gains))]
        live = np.nonzero(self.gains.max(axis=1) >= floor)[0]
        order = np.argsort(-self.gains[live], axis=1, kind="stable")[:, :top]
        for e, row_order in zip(live, order):
            row = []
            for f in row_order:
                g = float(self.gains[e, f])
                if g < floor or g == -np.inf:
                    break
                slot, r = divmod(int(f), w * w)
                i, j = divmod(r, w)
                kind, a, b = _SLOTS[slot]
                if kind == MoveKind.SWAP_STAR:
                    a, b = self._swap_star_where(e, i, j)
                row.append(Move(g, kind, i, j, a, b))
            cands[e] = row
        return cands


def _grouped_pair_moves(
    problem: Problem,
    pairs: tuple[Agents, Agents, Routes, Routes],
    dn: NDArray[np.float64] | None,
) -> Iterator[tuple[NDArray[np.intp], _Grid]]:
    """``(pair indices, their _Grid)`` per group of pairs of similar width.

    ``pairs``: ``(lo, hi, routes_lo, routes_hi)`` as in :func:`best_pair_moves`.
    Padding does not change a result: every entry is computed on its own and
    ties are broken by index, so a pair's moves do not depend on its group.
    Nothing is yielded without tasks or pairs.
    """
    lo, hi, routes_lo, routes_hi = pairs
    if problem.n_tasks == 0 or len(lo) == 0:
        return
    if dn is None:
        dn = node_distances(problem)
    width = np.array([1 + max(len(a), len(b)) for a, b in zip(routes_lo, routes_hi)])
    group = np.searchsorted(_WIDTHS, width)
    for g in np.unique(group):
        sel = np.nonzero(group == g)[0]
        rl, rh = [routes_lo[e] for e in sel], [routes_hi[e] for e in sel]
        # grid width: every route has a free slot, position ``len`` is the end;
        # the per-position arrays are padded by 3 so that segments of 3 can look past it
        w = 1 + max(max(map(len, rl), default=0), max(map(len, rh), default=0))
        P = _side(rl, lo[sel], w + 3, dn, problem.n_agents)
        Q = _side(rh, hi[sel], w + 3, dn, problem.n_agents)
        lim = problem.route_limits  # each agent's own capacity
        yield sel, _pair_moves(problem, P, Q, w, dn, lim[lo[sel]], lim[hi[sel]])


def _pair_moves(
    problem: Problem,
    P: _Side,
    Q: _Side,
    w: int,
    dn: NDArray[np.float64],
    cap_p: NDArray[np.intp],
    cap_q: NDArray[np.intp],
) -> _Grid:
    """The gains of the whole move set on one group of pairs, routes ``P`` and ``Q``.

    ``w``: the grid width (one more than the longest route of the group);
    ``cap_p``, ``cap_q``: the route limits of each pair's two agents.
    """
    n_e = len(P.R)
    W = w + 3
    cp, cq = cap_p[:, None, None], cap_q[:, None, None]
    dtt = problem.task_task_dist
    m, n = P.ln[:, None, None], Q.ln[:, None, None]
    # I_pq[e, s, d]: node before Q's position d -> P[s]; I_qp likewise; D_pq: P[s] -> Q[d]
    I_pq = dn[Q.pn[:, None, :], P.R[:, :, None]]
    I_qp = dn[P.pn[:, None, :], Q.R[:, :, None]]
    D_pq = dtt[P.R[:, :, None], Q.R[:, None, :]]
    D_qp = D_pq.transpose(0, 2, 1)
    gx = np.arange(w)[None, :, None]  # first grid index
    gy = np.arange(w)[None, None, :]  # second grid index
    grids: dict[tuple[MoveKind, int, int], NDArray[np.float64]] = {}

    def segments(S: _Side, D: _Side, into, dd, ns, nd, cap, one: MoveKind, block: MoveKind) -> None:
        """Gains of moving S[s : s+l] (l = 1, 2, 3, both ways) into D at position p."""
        before = np.arange(W)[None, None, :] < D.ln[:, None, None]
        tail = np.where(before, dd - D.leg[:, None, :], 0.0)[:, :, :w]
        head = into[:, :, :w]
        for seg in (1, 2, 3):
            ok = (gx + seg <= ns) & (gy <= nd) & (nd + seg <= cap)
            save = S.save[seg][:, :w, None]
            ways = ((0, seg - 1),) if seg == 1 else ((0, seg - 1), (seg - 1, 0))
            for first, last in ways:
                ins = head[:, first : first + w] + tail[:, last : last + w]
                slot = (one, 0, 0) if seg == 1 else (block, seg, int(first > 0))
                grids[slot] = np.where(ok, save - ins, -np.inf)

    segments(P, Q, I_pq, D_pq, m, n, cq, MoveKind.RELOCATE_PQ, MoveKind.SEGMENT_PQ)
    segments(Q, P, I_qp, D_qp, n, m, cp, MoveKind.RELOCATE_QP, MoveKind.SEGMENT_QP)
    # swap*: the plain insertion cost of each task into the whole other route
    tail_q = np.where(np.arange(W)[None, None, :] < n, D_pq - Q.leg[:, None, :], 0.0)
    tail_p = np.where(np.arange(W)[None, None, :] < m, D_qp - P.leg[:, None, :], 0.0)
    ins_pq = np.where((gy <= n) & (gx < m), I_pq[:, :w, :w] + tail_q[:, :w, :w], np.inf)
    ins_qp = np.where((gy <= m) & (gx < n), I_qp[:, :w, :w] + tail_p[:, :w, :w], np.inf)
    a_pq, gap_pq = _insert_without(ins_pq, I_pq, D_pq, Q, w)  # P[x] into Q - Q[y]: [e, x, y]
    a_qp, gap_qp = _insert_without(ins_qp, I_qp, D_qp, P, w)  # Q[y] into P - P[x]: [e, y, x]
    ok = (gx < m) & (gy < n)
    sp, sq = P.save[1][:, :w, None], Q.save[1][:, None, :w]
    star = np.where(ok, sp + sq - a_pq - a_qp.transpose(0, 2, 1), -np.inf)
    grids[MoveKind.SWAP_STAR, 0, 0] = star
    # cross-exchange P[x : x+a] <-> Q[y : y+b], orientation kept; (1, 1) is swap
    Ipq, Iqp_t = I_pq[:, :w, :w], I_qp[:, :w, :w].transpose(0, 2, 1)
    for a, b in ((1, 1), (1, 2), (2, 1), (2, 2)):
        old = (P.leg[:, :w] + P.leg[:, a : a + w])[:, :, None] + (
            Q.leg[:, :w] + Q.leg[:, b : b + w]
        )[:, None, :]
        back_p = np.where(gx + a < m, D_qp[:, b - 1 : b - 1 + w, a : a + w].transpose(0, 2, 1), 0.0)
        back_q = np.where(gy + b < n, D_pq[:, a - 1 : a - 1 + w, b : b + w], 0.0)
        ok = (gx + a <= m) & (gy + b <= n) & (m - a + b <= cp) & (n - b + a <= cq)
        slot = (MoveKind.SWAP, 0, 0) if (a, b) == (1, 1) else (MoveKind.CROSS, a, b)
        grids[slot] = np.where(ok, old - Iqp_t - back_p - Ipq - back_q, -np.inf)
    # tails: cut P at x (0..m) and Q at y (0..n), each new tail forward or reversed
    # (the routes are open): P[:x] + Q[y:][::-1], Q[:y] + P[x:][::-1]
    last_p = P.R[np.arange(n_e), np.maximum(P.ln - 1, 0)]
    last_q = Q.R[np.arange(n_e), np.maximum(Q.ln - 1, 0)]
    into_p = {  # the new tail of P: Q[y:] or reversed (it then starts at Q's last task)
        0: np.where(gy < n, Iqp_t, 0.0),
        1: np.where(gy < n, dn[P.pn[:, :w], last_q[:, None]][:, :, None], 0.0),
    }
    into_q = {
        0: np.where(gx < m, Ipq, 0.0),
        1: np.where(gx < m, dn[Q.pn[:, :w], last_p[:, None]][:, None, :], 0.0),
    }
    old_t = P.leg[:, :w, None] + Q.leg[:, None, :w]
    ok = (gx <= m) & (gy <= n) & ~((gx == m) & (gy == n))
    ok &= (gx + n - gy <= cp) & (gy + m - gx <= cq)
    grids[MoveKind.TAILS, 0, 0] = np.where(ok, old_t - (into_p[0] + into_q[0]), -np.inf)
    for ru, rv in ((1, 1), (1, 0), (0, 1)):
        grids[MoveKind.TAILS_REVERSED, ru, rv] = np.where(
            ok, old_t - into_p[ru] - into_q[rv], -np.inf
        )
    gains = np.stack([grids[s] for s in _SLOTS], axis=1).reshape(n_e, -1)
    return _Grid(gains, w, ins_pq, gap_pq, ins_qp, gap_qp)
