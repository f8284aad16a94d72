"""Phase 3: decentralised improvement after consensus (``improve="route" | "trade"``).

Consensus (Phases 1 and 2) ends on a greedy-like allocation. Phase 3 starts
from the agreed allocation (after convergence, or the valid allocation of a
capped run, :func:`~mrta_opt.consensus.allocation.final_routes`) and improves
it round by round. Every round ends in a valid allocation and the total
distance never increases.

``route``: each agent re-orders its own route, with no messages, in one round:
exactly by a Held-Karp dynamic program up to :data:`HELD_KARP_MAX` tasks,
by 2-opt and or-opt moves (segments of 1-3 tasks) on longer routes.

``trade``: ``route``, then exchanges between neighbours of the communication
graph until no neighbour pair has an improving move.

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
by the score (by at least the raw gain where a route is longer). On the
tuning worlds (validation worlds 100-159 and generated ones) this adds
0.15-0.5 % (mean cost) at 15-20 agents for 5-10 ms at 20 x 80.

Both sides of a pair evaluate it in the same canonical order (lower agent
first), by a computation that does not depend on which other pairs are
evaluated beside it, so they compute bit-identical gains.
:func:`best_pair_moves` evaluates the whole move set for many pairs at once
with numpy (pairs grouped by route length), :func:`apply_move` applies one;
:data:`MOVE_KINDS` names the kinds.

What an agent knows
-------------------
Its own start and route, the public task positions and ``L_t``, whether its
links may lose messages (``drop_prob > 0``), and what its neighbours sent
it. Nothing else: in particular it knows a neighbour's route and start only
from that neighbour's messages (a *cache*, tagged with the sender's route
version), and never anything about agents it is not linked to.

The protocol, one synchronous round
-----------------------------------
Round 1 first re-orders every route (no messages) and makes every agent owe
its neighbours a *hello* (its start and route). Then every round runs:

1. **Resolve doubt.** A proposer that confirmed a trade but did not hear the
   acknowledgement (step 6) is *in doubt*: it asks its partner ``query``; the
   partner answers from its decision log ``committed`` or ``aborted`` with
   its route (2 messages). Until it knows, the agent sends no update and
   takes part in no trade.
2. **Updates.** Every agent sends its start, route and route version to each
   neighbour that does not have its current version yet (the hello is the
   first such update). On lossy links the receiver acknowledges it, and the
   sender repeats the update each round until acknowledged; on reliable
   links one send suffices.
3. **Propose.** Every agent not in doubt evaluates the move set against each
   neighbour it holds a route of, from its own route and its cache, and sends
   its best improving move to that one neighbour, with its own start and
   route (best: the largest gain; exact ties go to the lower pair of
   indices). No improving move: no message.
4. **Accept.** Every agent not in doubt that received proposals re-evaluates
   each with its own true route and the proposer's route from the message,
   and accepts the best one, if it improves and either the agent proposed
   nothing, or it ranks above the agent's own proposal, or the two agents
   proposed to each other and the acceptor has the lower index. The
   ``accept`` carries the chosen move (task indices only). An agent accepts
   at most one proposal per round; the others are left unanswered.
5. **Confirm.** A proposer that receives an accept and accepted nothing
   itself this round sends ``confirm``; otherwise it stays silent and the
   trade is aborted. The acceptor *decides*: the trade commits exactly when
   it holds the confirmation. It then applies the move to both routes,
   re-orders them and logs the decision; without a confirmation by the end of
   the round it logs ``aborted`` and nothing changes.
6. **Acknowledge** (lossy links only). The acceptor that committed sends
   ``ack``; the proposer applies the trade when it holds the ack. A lost
   confirm or ack leaves the proposer in doubt (step 1), never the
   allocation: the decision was taken by the one agent that holds it, and
   each task stays on exactly one route whatever is lost. On reliable links
   the proposer applies the trade when it confirms.

Each agent takes part in at most one trade per round: an acceptor holds one
accept, a proposer proposed to one neighbour and does not confirm when it
accepted someone else. After a commit, both partners owe the new route to
their other neighbours (step 2 of the next round).

Every message is counted (``messages``; lost ones too) and ``delivered``
counts those received; a lost message is drawn with probability
``drop_prob`` from the engine's generator. The run stops after the first
*quiet* round, in which no agent had anything to send: then every cache is
current and nobody found an improving move, so no neighbour pair has one
(a local optimum of the move set, status ``local_optimum``); or at the round
cap (``round_cap``). That stopping test is the engine's observation, as is
consensus convergence. Under the global ordering of pair gains, a round with
reliable links and a proposal always commits at least the best trade of the
network, so trading ends.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from functools import cache

import numpy as np
from numpy.typing import NDArray

from mrta_opt.consensus.graphs import CommGraph
from mrta_opt.problem import Problem

__all__ = [
    "HELD_KARP_MAX",
    "IMPROVE_MODES",
    "MOVE_KINDS",
    "Improver",
    "TradeRecord",
    "apply_move",
    "best_pair_moves",
    "candidate_moves",
    "held_karp",
    "node_distances",
    "reorder_route",
]

IMPROVE_MODES = ("none", "route", "trade")
HELD_KARP_MAX = 10
# kinds 0-8 of best_pair_moves / apply_move (0, 5: lo->hi; 1, 6: hi->lo; 8: tails reversed)
MOVE_KINDS = (
    "relocate",
    "relocate",
    "swap",
    "tails",
    "swap*",
    "segment",
    "segment",
    "cross",
    "tails-reversed",
)
TOL = 1e-9  # relative to the mission scale
# moves evaluated on re-ordered routes (see the module docstring; 0 turns it off):
REORDER_CANDIDATES = 3  # distinct candidate moves per pair
REORDER_POOL = 12  # ... taken from the 12 largest raw gains
REORDER_FLOOR = 0.05  # ... down to -0.05 mission-scale units (scale = greedy cost / 1000)
REORDER_MAX_LEN = 7  # new routes longer than this keep their raw gain

Route = list[int]
Move = tuple[float, int, int, int, int, int]  # gain, kind, x, y, u, v


# -- route re-ordering (local, no messages) -----------------------------------
@cache
def _masks_by_size(n: int) -> tuple[NDArray[np.int64], ...]:
    masks = np.arange(1 << n, dtype=np.int64)
    pop = np.array([bin(m).count("1") for m in range(1 << n)])
    return tuple(masks[pop == s] for s in range(n + 1))


_ENUMERATE_MAX = 6


@cache
def _permutations(n: int) -> NDArray[np.intp]:
    return np.array(list(itertools.permutations(range(n))), dtype=np.intp)


def held_karp(d0: NDArray[np.float64], d: NDArray[np.float64]) -> tuple[float, list[int]]:
    """Shortest open path from a start through every task, exactly.

    Up to 6 tasks every order is tried at once (cheaper), beyond by a
    dynamic program over subsets (Held-Karp).

    Parameters
    ----------
    d0 : ndarray, shape (n,)
        Distance from the start to each task.
    d : ndarray, shape (n, n)
        Task-to-task distances.

    Returns
    -------
    (cost, order)
        The length and the visiting order (indices into ``d0``).
    """
    n = len(d0)
    if n == 0:
        return 0.0, []
    if n == 1:
        return float(d0[0]), [0]
    if n <= _ENUMERATE_MAX:  # few tasks: every order at once is cheaper than the DP
        perms = _permutations(n)
        cost = d0[perms[:, 0]]
        for j in range(1, n):
            cost = cost + d[perms[:, j - 1], perms[:, j]]
        best = int(np.argmin(cost))
        return float(cost[best]), [int(t) for t in perms[best]]
    idx = np.arange(n)
    bit = (1 << idx).astype(np.int64)
    dp = np.full((1 << n, n), np.inf)
    par = np.full((1 << n, n), -1, dtype=np.intp)
    dp[bit, idx] = d0
    layers = _masks_by_size(n)
    for s in range(2, n + 1):
        masks = layers[s]
        has = (masks[:, None] & bit) != 0  # (c, n): j in mask
        prev = masks[:, None] ^ bit  # mask without j (for j in mask)
        cand = dp[prev] + d.T[None]  # cand[c, j, k] = dp[mask - j, k] + d[k, j]
        k = cand.argmin(axis=2)
        val = cand.min(axis=2)  # the value at k (cheaper than gathering it)
        dp[masks] = np.where(has, val, np.inf)
        par[masks] = k
    full = (1 << n) - 1
    last = int(np.argmin(dp[full]))
    cost = float(dp[full, last])
    order, mask = [], full
    while last >= 0:
        order.append(last)
        nxt = int(par[mask, last]) if mask != int(bit[last]) else -1
        mask ^= int(bit[last])
        last = nxt
    return cost, order[::-1]


def _route_cost(problem: Problem, agent: int, route: Route) -> float:
    return problem.route_cost(agent, route) if route else 0.0


def _local_search_order(problem: Problem, agent: int, route: Route, tol: float) -> Route:
    """2-opt and or-opt (segments of 1-3, either direction) to a local optimum."""
    dat, dtt = problem.agent_task_dist[agent], problem.task_task_dist
    p = list(route)
    n = len(p)

    def prev_d(i: int, t: int) -> float:  # distance from the node before position i to t
        return float(dat[t] if i == 0 else dtt[p[i - 1], t])

    improved = True
    while improved:
        improved = False
        for i in range(n - 1):  # 2-opt: reverse p[i..k]
            for k in range(i + 1, n):
                nxt = 0.0 if k + 1 == n else float(dtt[p[k], p[k + 1]])
                new_nxt = 0.0 if k + 1 == n else float(dtt[p[i], p[k + 1]])
                delta = prev_d(i, p[k]) + new_nxt - prev_d(i, p[i]) - nxt
                if delta < -tol:
                    p[i : k + 1] = p[i : k + 1][::-1]
                    improved = True
        for seg in (1, 2, 3):  # or-opt: move p[i:i+seg] elsewhere, either way round
            i = 0
            while i + seg <= n:
                f, last = p[i], p[i + seg - 1]
                before = dat[f] if i == 0 else dtt[p[i - 1], f]
                if i + seg < n:
                    after = p[i + seg]
                    bridge = dat[after] if i == 0 else dtt[p[i - 1], after]
                    save = before + dtt[last, after] - bridge
                else:
                    save = before
                rest = np.array(p[:i] + p[i + seg :], dtype=np.intp)
                old = np.zeros(rest.size + 1)
                if rest.size:
                    old[0] = dat[rest[0]]
                    old[1:-1] = dtt[rest[:-1], rest[1:]]
                best, move = save - tol, None
                for a, b in ((f, last), (last, f)):
                    into = np.empty(rest.size + 1)
                    into[0] = dat[a]
                    into[1:] = dtt[rest, a]
                    out = np.zeros(rest.size + 1)
                    out[:-1] = dtt[b, rest]
                    ins = into + out - old
                    if a == f:
                        ins[i] = np.inf  # the segment's own place
                    q = int(np.argmin(ins))
                    if ins[q] < best:
                        best, move = float(ins[q]), (q, a == f)
                if move is not None:
                    q, forward = move
                    piece = p[i : i + seg] if forward else p[i : i + seg][::-1]
                    rest_l = p[:i] + p[i + seg :]
                    p = rest_l[:q] + piece + rest_l[q:]
                    improved = True
                i += 1
    return p


def reorder_route(
    problem: Problem,
    agent: int,
    route: Route,
    tol: float = 0.0,
    memo: dict[tuple[int, frozenset[int]], tuple[int, ...]] | None = None,
) -> Route:
    """``route`` re-ordered: exact up to :data:`HELD_KARP_MAX` tasks, 2-opt/or-opt beyond.

    The input order is kept unless the new one is shorter by more than ``tol``,
    so re-ordering never lengthens a route. ``memo`` (optional) keeps the
    Held-Karp orders by ``(agent, set of tasks)``; it changes no result.
    """
    n = len(route)
    if n <= 1:
        return list(route)
    old = _route_cost(problem, agent, route)
    if n <= HELD_KARP_MAX:
        key = (agent, frozenset(route))
        new_t = memo.get(key) if memo is not None else None
        if new_t is None:
            srt = sorted(route)  # the order found does not depend on the input order
            idx = np.asarray(srt, dtype=np.intp)
            d0 = problem.agent_task_dist[agent, idx]
            d = problem.task_task_dist[np.ix_(idx, idx)]
            _, order = held_karp(d0, d)
            new_t = tuple(int(srt[j]) for j in order)
            if memo is not None:
                memo[key] = new_t
        new = list(new_t)
    else:
        new = _local_search_order(problem, agent, route, tol)
    return new if _route_cost(problem, agent, new) < old - tol else list(route)


# -- the pair move set, vectorised over pairs ------------------------------------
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


def _side(routes, start: NDArray[np.intp], W: int, dn: NDArray[np.float64], n_a: int) -> _Side:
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
    save, bridge1 = {}, None
    for seg in (1, 2, 3):
        nxt = np.zeros_like(R)
        nxt[:, :-seg] = R[:, seg:]
        leg_after = np.zeros_like(leg)
        leg_after[:, :-seg] = leg[:, seg:]
        bridge = np.where(pos[None] + seg < ln[:, None], dn[pn, nxt], 0.0)
        fits = pos[None] + seg <= ln[:, None]
        save[seg] = np.where(fits, leg + leg_after - bridge, -np.inf)
        if seg == 1:
            bridge1 = bridge
    return _Side(R, pn, ln, leg, bridge1, save)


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


def best_pair_moves(
    problem: Problem,
    lo: NDArray[np.intp],
    hi: NDArray[np.intp],
    routes_lo: list[tuple[int, ...]],
    routes_hi: list[tuple[int, ...]],
    dn: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], ...]:
    """Best move of the move set for each pair ``(lo[e], hi[e])``.

    ``dn`` is :func:`node_distances` of the problem (computed when omitted).
    Returns ``(gain, kind, x, y, u, v)`` per pair: the decrease of the pair's
    total distance (``-inf`` when no move is possible) and the move (see
    :func:`apply_move`). Ties go to the first move in the order of
    :data:`MOVE_KINDS` (segment relocation by length 2, 3 and forward before
    reversed, cross-exchange by lengths (1, 2), (2, 1), (2, 2), reversed
    tails both, ``p``'s, ``q``'s), then by ``x``, then ``y``. A pair's result
    does not depend on the other pairs of the call.
    """
    n_e = len(lo)
    out = (np.full(n_e, -np.inf), *(np.zeros(n_e, dtype=np.intp) for _ in range(5)))
    if problem.n_tasks == 0 or n_e == 0:
        return out
    for sel, res in _grouped_pair_moves(problem, lo, hi, routes_lo, routes_hi, dn):
        for o, r in zip(out, res):
            o[sel] = r
    return out


def candidate_moves(
    problem: Problem,
    lo: NDArray[np.intp],
    hi: NDArray[np.intp],
    routes_lo: list[tuple[int, ...]],
    routes_hi: list[tuple[int, ...]],
    top: int,
    dn: NDArray[np.float64] | None = None,
    floor: float = -np.inf,
) -> list[list[Move]]:
    """The ``top`` moves of largest raw gain (at least ``floor``) of each pair, best first.

    Moves as in :func:`best_pair_moves`, whose best is the first of each list
    (when its gain reaches ``floor``); ties in the same order.
    """
    out: list[list[Move]] = [[] for _ in lo]
    if problem.n_tasks == 0 or len(lo) == 0:
        return out
    for sel, res in _grouped_pair_moves(problem, lo, hi, routes_lo, routes_hi, dn, top, floor):
        for e, c in zip(sel, res[-1]):
            out[e] = c
    return out


_WIDTHS = np.array([4, 6, 8, 11, 16, 23, 32, 45, 64, 90, 128])


def _grouped_pair_moves(problem, lo, hi, routes_lo, routes_hi, dn, top=0, floor=-np.inf):
    """``(pair indices, _pair_moves result)`` per group of pairs of similar width.

    Padding does not change a result: every entry is computed on its own and
    ties are broken by index, so a pair's moves do not depend on its group.
    """
    if dn is None:
        dn = node_distances(problem)
    width = np.array([1 + max(len(a), len(b)) for a, b in zip(routes_lo, routes_hi)])
    group = np.searchsorted(_WIDTHS, width)
    for g in np.unique(group):
        sel = np.nonzero(group == g)[0]
        routes = [routes_lo[e] for e in sel], [routes_hi[e] for e in sel]
        yield sel, _pair_moves(problem, lo[sel], hi[sel], *routes, dn, top, floor)


def _pair_moves(problem, lo, hi, routes_lo, routes_hi, dn, top=0, floor=-np.inf):
    """:func:`best_pair_moves` on one group of pairs (padded to their widest)."""
    n_e = len(lo)
    n_a = problem.n_agents
    cap = problem.max_route_length
    # grid width: every route has a free slot, position ``len`` is the end;
    # W pads the per-position arrays so that segments of 3 can look past it
    w = 1 + max(max(map(len, routes_lo), default=0), max(map(len, routes_hi), default=0))
    W = w + 3
    dtt = problem.task_task_dist
    P = _side(routes_lo, lo, W, dn, n_a)
    Q = _side(routes_hi, hi, W, dn, n_a)
    m, n = P.ln[:, None, None], Q.ln[:, None, None]
    # I_pq[e, s, d]: node before Q's position d -> P[s]; I_qp likewise; D_pq: P[s] -> Q[d]
    I_pq = dn[Q.pn[:, None, :], P.R[:, :, None]]
    I_qp = dn[P.pn[:, None, :], Q.R[:, :, None]]
    D_pq = dtt[P.R[:, :, None], Q.R[:, None, :]]
    D_qp = D_pq.transpose(0, 2, 1)
    gx = np.arange(w)[None, :, None]  # first grid index
    gy = np.arange(w)[None, None, :]  # second grid index

    def segments(S: _Side, D: _Side, into, dd, ns, nd):
        """Gains of moving S[s : s+l] (l = 1, 2, 3, both ways) into D at position p."""
        before = np.arange(W)[None, None, :] < D.ln[:, None, None]
        tail = np.where(before, dd - D.leg[:, None, :], 0.0)[:, :, :w]
        head = into[:, :, :w]
        out = []
        for seg in (1, 2, 3):
            ok = (gx + seg <= ns) & (gy <= nd) & (nd + seg <= cap)
            save = S.save[seg][:, :w, None]
            ways = ((0, seg - 1),) if seg == 1 else ((0, seg - 1), (seg - 1, 0))
            for first, last in ways:
                ins = head[:, first : first + w] + tail[:, last : last + w]
                out.append(np.where(ok, save - ins, -np.inf))
        return out  # [l1, l2 fwd, l2 rev, l3 fwd, l3 rev]

    seg_pq = segments(P, Q, I_pq, D_pq, m, n)
    seg_qp = segments(Q, P, I_qp, D_qp, n, m)
    # swap*: the plain insertion cost of each task into the whole other route
    tail_q = np.where(np.arange(W)[None, None, :] < n, D_pq - Q.leg[:, None, :], 0.0)
    tail_p = np.where(np.arange(W)[None, None, :] < m, D_qp - P.leg[:, None, :], 0.0)
    ins_pq = np.where((gy <= n) & (gx < m), I_pq[:, :w, :w] + tail_q[:, :w, :w], np.inf)
    ins_qp = np.where((gy <= m) & (gx < n), I_qp[:, :w, :w] + tail_p[:, :w, :w], np.inf)
    a_pq, gap_pq = _insert_without(ins_pq, I_pq, D_pq, Q, w)  # P[x] into Q - Q[y]: [e, x, y]
    a_qp, gap_qp = _insert_without(ins_qp, I_qp, D_qp, P, w)  # Q[y] into P - P[x]: [e, y, x]
    ok = (gx < m) & (gy < n)
    sp, sq = P.save[1][:, :w, None], Q.save[1][:, None, :w]
    swap_star = np.where(ok, sp + sq - a_pq - a_qp.transpose(0, 2, 1), -np.inf)
    # cross-exchange P[x : x+a] <-> Q[y : y+b], orientation kept; (1, 1) is swap
    Ipq, Iqp_t = I_pq[:, :w, :w], I_qp[:, :w, :w].transpose(0, 2, 1)
    cross = {}
    for a, b in ((1, 1), (1, 2), (2, 1), (2, 2)):
        old = (P.leg[:, :w] + P.leg[:, a : a + w])[:, :, None] + (
            Q.leg[:, :w] + Q.leg[:, b : b + w]
        )[:, None, :]
        back_p = np.where(gx + a < m, D_qp[:, b - 1 : b - 1 + w, a : a + w].transpose(0, 2, 1), 0.0)
        back_q = np.where(gy + b < n, D_pq[:, a - 1 : a - 1 + w, b : b + w], 0.0)
        ok = (gx + a <= m) & (gy + b <= n) & (m - a + b <= cap) & (n - b + a <= cap)
        cross[a, b] = np.where(ok, old - Iqp_t - back_p - Ipq - back_q, -np.inf)
    # tails: cut P at x (0..m) and Q at y (0..n)
    new_t = np.where(gy < n, Iqp_t, 0.0) + np.where(gx < m, Ipq, 0.0)
    old_t = P.leg[:, :w, None] + Q.leg[:, None, :w]
    ok = (gx <= m) & (gy <= n) & ~((gx == m) & (gy == n))
    ok &= (gx + n - gy <= cap) & (gy + m - gx <= cap)
    tails = np.where(ok, old_t - new_t, -np.inf)
    # tails, either reversed (the routes are open): P[:x] + Q[y:][::-1], Q[:y] + P[x:][::-1]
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
    tails_rev = {
        (ru, rv): np.where(ok, old_t - into_p[ru] - into_q[rv], -np.inf)
        for ru, rv in ((1, 1), (1, 0), (0, 1))
    }
    # the slots, in tie order: (gains[e, x, y], kind, u, v); None: u, v from arrays
    slots = [
        (seg_pq[0], 0, 0, 0),
        (seg_qp[0], 1, 0, 0),
        (cross[1, 1], 2, 0, 0),
        (tails, 3, 0, 0),
        (swap_star, 4, None, None),
        (seg_pq[1], 5, 2, 0),
        (seg_pq[2], 5, 2, 1),
        (seg_pq[3], 5, 3, 0),
        (seg_pq[4], 5, 3, 1),
        (seg_qp[1], 6, 2, 0),
        (seg_qp[2], 6, 2, 1),
        (seg_qp[3], 6, 3, 0),
        (seg_qp[4], 6, 3, 1),
        (cross[1, 2], 7, 1, 2),
        (cross[2, 1], 7, 2, 1),
        (cross[2, 2], 7, 2, 2),
        (tails_rev[1, 1], 8, 1, 1),
        (tails_rev[1, 0], 8, 1, 0),
        (tails_rev[0, 1], 8, 0, 1),
    ]
    allm = np.stack([s[0] for s in slots], axis=1).reshape(n_e, -1)
    best = np.argmax(allm, axis=1)
    gain = allm[np.arange(n_e), best]
    slot, rest = np.divmod(best, w * w)
    x, y = np.divmod(rest, w)
    kind = np.array([s[1] for s in slots], dtype=np.intp)[slot]
    u = np.array([s[2] or 0 for s in slots], dtype=np.intp)[slot]
    v = np.array([s[3] or 0 for s in slots], dtype=np.intp)[slot]
    for e in np.nonzero(kind == 4)[0]:  # swap*: where the two tasks go
        i, j = x[e], y[e]
        u[e] = _insert_position(ins_pq[e, i], gap_pq[e, i, j], j)
        v[e] = _insert_position(ins_qp[e, j], gap_qp[e, j, i], i)
    if not top:
        return gain, kind, x, y, u, v
    # the ``top`` largest raw gains of each pair, in the tie order of the best
    # (a stable sort: equal gains by slot, then x, then y, whatever the width)
    kinds = np.array([s[1] for s in slots], dtype=np.intp)
    us = np.array([s[2] or 0 for s in slots], dtype=np.intp)
    vs = np.array([s[3] or 0 for s in slots], dtype=np.intp)
    live = np.nonzero(gain >= floor)[0]
    order = np.argsort(-allm[live], axis=1, kind="stable")[:, :top]
    cands: list[list[Move]] = [[] for _ in range(n_e)]
    for e, row_order in zip(live, order):
        row = []
        for f in row_order:
            g = float(allm[e, f])
            if g < floor or g == -np.inf:
                break
            sl, r = divmod(int(f), w * w)
            i, j = divmod(r, w)
            k, a, b = int(kinds[sl]), int(us[sl]), int(vs[sl])
            if k == 4:
                a = _insert_position(ins_pq[e, i], gap_pq[e, i, j], j)
                b = _insert_position(ins_qp[e, j], gap_qp[e, j, i], i)
            row.append((g, k, i, j, a, b))
        cands[e] = row
    return gain, kind, x, y, u, v, cands


def node_distances(problem: Problem) -> NDArray[np.float64]:
    """Distances from every node (agents ``0..n_a-1``, then tasks) to every task."""
    return np.vstack([problem.agent_task_dist, problem.task_task_dist])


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

    kind 0: ``p[x]`` moves into ``q`` at position ``y``; kind 1: ``q[x]`` into
    ``p`` at ``y``; kind 2: ``p[x]`` and ``q[y]`` swap places; kind 3: tails
    after cuts ``x`` in ``p`` and ``y`` in ``q`` are exchanged; kind 4
    (SWAP*): ``p[x]`` and ``q[y]`` leave their routes, ``p[x]`` enters the
    shortened ``q`` at ``u`` and ``q[y]`` the shortened ``p`` at ``v``; kind 5:
    the segment ``p[x : x+u]`` (reversed when ``v``) moves into ``q`` at ``y``;
    kind 6: ``q[x : x+u]`` into ``p`` likewise; kind 7 (cross-exchange):
    ``p[x : x+u]`` and ``q[y : y+v]`` trade places; kind 8: as kind 3, with
    the tail that ``p`` receives reversed when ``u`` and the one ``q``
    receives reversed when ``v``.
    """
    p, q = list(p), list(q)
    if kind == 0:
        t = p.pop(x)
        q.insert(y, t)
    elif kind == 1:
        t = q.pop(x)
        p.insert(y, t)
    elif kind == 2:
        p[x], q[y] = q[y], p[x]
    elif kind == 3:
        p, q = p[:x] + q[y:], q[:y] + p[x:]
    elif kind == 4:
        tp, tq = p.pop(x), q.pop(y)
        q.insert(u, tp)
        p.insert(v, tq)
    elif kind in (5, 6):
        src, dst = (p, q) if kind == 5 else (q, p)
        seg = src[x : x + u]
        del src[x : x + u]
        dst[y:y] = seg[::-1] if v else seg
    elif kind == 7:
        p, q = p[:x] + q[y : y + v] + p[x + u :], q[:y] + p[x : x + u] + q[y + v :]
    elif kind == 8:
        p, q = p[:x] + (q[y:][::-1] if u else q[y:]), q[:y] + (p[x:][::-1] if v else p[x:])
    else:
        raise ValueError(f"unknown move kind {kind}")
    return p, q


# -- the protocol ---------------------------------------------------------------------
@dataclass(frozen=True)
class TradeRecord:
    """A committed trade: who proposed, who accepted, which move, its gain."""

    round: int
    proposer: int
    acceptor: int
    kind: str
    gain: float


@dataclass
class RoundReport:
    """What one phase-3 round did (the engine turns it into a ``StepResult``)."""

    messages: int = 0
    delivered: int = 0
    trades: list[TradeRecord] = field(default_factory=list)
    quiet: bool = False


class Improver:
    """Phase 3 on one world: agents' routes, caches, protocol state and accounting.

    Parameters
    ----------
    problem : Problem
        The world.
    graph : CommGraph
        Who hears whom.
    routes : sequence of sequence of int
        A valid allocation (the result of consensus).
    mode : {"route", "trade"}
        Re-order own routes only, or also trade with neighbours.
    rng : numpy.random.Generator
        Draws the message losses (the engine's generator).
    drop_prob : float
        Probability that a message is lost.
    scale : float
        Mission scale; the improvement threshold is ``1e-9 * scale``.
    """

    def __init__(
        self,
        problem: Problem,
        graph: CommGraph,
        routes: tuple[tuple[int, ...], ...] | list[list[int]],
        mode: str,
        rng: np.random.Generator,
        drop_prob: float = 0.0,
        scale: float = 1.0,
    ) -> None:
        if mode not in ("route", "trade"):
            raise ValueError(f"Improver mode must be 'route' or 'trade', got {mode!r}")
        self.problem = problem
        self.mode = mode
        self.rng = rng
        self.drop_prob = float(drop_prob)
        self.reliable = self.drop_prob == 0.0
        self.tol = TOL * float(scale)
        n_a = problem.n_agents
        self.routes: list[Route] = [list(r) for r in routes]
        self.nbrs: list[list[int]] = [[int(k) for k in row if k >= 0] for row in graph.neighbours]
        self.version = [0] * n_a
        self.cache: list[dict[int, tuple[int, tuple[int, ...]]]] = [{} for _ in range(n_a)]
        self.owe: list[set[int]] = [set() for _ in range(n_a)]
        self.doubt: list[tuple[int, int] | None] = [None] * n_a
        self.log: dict[int, tuple[bool, int, tuple[int, ...], int, tuple[int, ...]]] = {}
        self._next_tid = 0
        self._memo: dict[tuple, Move] = {}
        self._hk: dict[tuple[int, frozenset[int]], tuple[int, ...]] = {}
        self._dn = node_distances(problem)
        self.acceptor_of: dict[int, int] = {}
        self.rounds = 0
        self.messages = 0
        self.delivered = 0
        self.trades: list[TradeRecord] = []
        self.quiet = False
        self.initial_cost = self.cost()

    # -- accounting -----------------------------------------------------------
    def cost(self) -> float:
        """Total distance of the current (decided) allocation."""
        return float(sum(_route_cost(self.problem, a, r) for a, r in enumerate(self.routes)))

    @property
    def status(self) -> str:
        """``"local_optimum"`` after a quiet round, else ``"round_cap"``."""
        return "local_optimum" if self.quiet else "round_cap"

    def _send(self, rep: RoundReport) -> bool:
        """Count one message; return whether it is delivered."""
        rep.messages += 1
        self.messages += 1
        if not self.reliable and self.rng.random() < self.drop_prob:
            return False
        rep.delivered += 1
        self.delivered += 1
        return True

    # -- pair evaluation -------------------------------------------------------------
    def _evaluate(
        self, pairs: list[tuple[int, tuple[int, ...], int, tuple[int, ...]]]
    ) -> list[Move]:
        """Best move of each ``(a, route_a, b, route_b)`` (memoised by content)."""
        keys = [(a, ra, b, rb) if a < b else (b, rb, a, ra) for a, ra, b, rb in pairs]
        todo = list(dict.fromkeys(k for k in keys if k not in self._memo))
        if todo:
            lo = np.array([k[0] for k in todo], dtype=np.intp)
            hi = np.array([k[2] for k in todo], dtype=np.intp)
            rl, rh = [k[1] for k in todo], [k[3] for k in todo]
            if REORDER_CANDIDATES:
                floor = -REORDER_FLOOR * self.tol / TOL
                cands = candidate_moves(
                    self.problem, lo, hi, rl, rh, REORDER_POOL, self._dn, floor
                )
                for k, c in zip(todo, cands):
                    self._memo[k] = self._reordered_best(k, c)
            else:
                gain, *move = best_pair_moves(self.problem, lo, hi, rl, rh, self._dn)
                for j, k in enumerate(todo):
                    self._memo[k] = (float(gain[j]), *(int(c[j]) for c in move))
        return [self._memo[k] for k in keys]

    def _reordered_best(self, key: tuple, cands: list[Move]) -> Move:
        """The best of ``cands`` by its gain once both new routes are re-ordered."""
        a, ra, b, rb = key
        if not cands:
            return (-np.inf, 0, 0, 0, 0, 0)  # no move within the floor
        p = self.problem
        base = _route_cost(p, a, ra) + _route_cost(p, b, rb)
        floor = -REORDER_FLOOR * self.tol / TOL
        seen: set = set()
        best: Move | None = None
        for mv in cands:
            if mv[0] < floor:
                break
            na, nb = apply_move(ra, rb, *mv[1:])
            sk = (frozenset(na), frozenset(nb))
            if sk in seen:
                continue
            seen.add(sk)
            if max(len(na), len(nb)) > REORDER_MAX_LEN:
                g = mv[0]  # long routes: the raw gain
            else:
                na = reorder_route(p, a, na, self.tol, self._hk)
                nb = reorder_route(p, b, nb, self.tol, self._hk)
                g = base - _route_cost(p, a, na) - _route_cost(p, b, nb)
            if best is None or g > best[0]:
                best = (g, *mv[1:])
            if len(seen) >= REORDER_CANDIDATES:
                break
        return best if best is not None else cands[0]

    def _rank(self, gain: float, a: int, b: int) -> tuple[float, int, int]:
        return (gain, -min(a, b), -max(a, b))

    # -- one round ---------------------------------------------------------------------
    def round(self) -> RoundReport:
        """Run one phase-3 round (see the module docstring); returns its report."""
        self.rounds += 1
        rep = RoundReport()
        self.acceptor_of = {}
        p = self.problem
        if self.rounds == 1:
            for a in range(p.n_agents):
                new = reorder_route(p, a, self.routes[a], self.tol)
                if new != self.routes[a]:
                    self.routes[a] = new
                    self.version[a] += 1
            if self.mode == "trade":
                for a in range(p.n_agents):
                    self.owe[a] = set(self.nbrs[a])
        if self.mode == "route":
            self.quiet = True  # every route is at its re-ordering optimum; nothing to send
            return rep
        self._resolve_doubts(rep)
        self._updates(rep)
        proposals = self._propose(rep)
        accepted = self._accept(proposals, rep)
        self._confirm(accepted, rep)
        self.quiet = rep.messages == 0
        rep.quiet = self.quiet
        return rep

    def _resolve_doubts(self, rep: RoundReport) -> None:
        for i, d in enumerate(self.doubt):
            if d is None:
                continue
            _, tid = d
            if self._send(rep) and self._send(rep):  # query to the partner, its answer
                self._learn(i, tid)

    def _learn(self, i: int, tid: int) -> None:
        """Proposer ``i`` learns the decision on trade ``tid``."""
        committed, k, route_k, ver_k, _ = self.log[tid]
        self.doubt[i] = None
        if committed:
            if self.cache[i].get(k, (-1,))[0] < ver_k:
                self.cache[i][k] = (ver_k, route_k)
            self.owe[i] = set(self.nbrs[i]) - {k}

    def _updates(self, rep: RoundReport) -> None:
        for i in range(self.problem.n_agents):
            if self.doubt[i] is not None or not self.owe[i]:
                continue
            msg = (self.version[i], tuple(self.routes[i]))
            for k in sorted(self.owe[i]):
                if self._send(rep):
                    if self.cache[k].get(i, (-1,))[0] < msg[0]:
                        self.cache[k][i] = msg
                    if self.reliable or self._send(rep):  # ack on lossy links
                        self.owe[i].discard(k)

    def _propose(self, rep: RoundReport) -> dict[int, tuple[int, tuple, int, int, int]]:
        """Each free agent's best move from what it knows; returns the proposals sent."""
        asks = []
        for i in range(self.problem.n_agents):
            if self.doubt[i] is not None:
                continue
            mine = tuple(self.routes[i])
            for k, (_, rk) in self.cache[i].items():
                asks.append((i, mine, k, rk))
        found = self._evaluate(asks)
        best: dict[int, tuple[tuple, int, Move]] = {}
        for (i, _, k, _), mv in zip(asks, found):
            if mv[0] <= self.tol:
                continue
            key = self._rank(mv[0], i, k)
            if i not in best or key > best[i][0]:
                best[i] = (key, k, mv)
        sent = {}
        for i in sorted(best):
            key, k, _ = best[i]
            delivered = self._send(rep)  # proposal: the move, i's start and route
            sent[i] = (k, key, delivered)
        return sent

    def _accept(
        self, proposals: dict[int, tuple[int, tuple, bool]], rep: RoundReport
    ) -> dict[int, tuple[int, Move]]:
        """Acceptors pick one received proposal each; returns {proposer: (acceptor, move)}."""
        inbox: dict[int, list[int]] = {}
        for i, (k, _, delivered) in proposals.items():
            if delivered and self.doubt[k] is None:
                inbox.setdefault(k, []).append(i)
        asks = [
            (k, tuple(self.routes[k]), i, tuple(self.routes[i]))
            for k in sorted(inbox)
            for i in inbox[k]
        ]
        found = iter(self._evaluate(asks))
        accepts: dict[int, tuple[int, Move]] = {}
        for k in sorted(inbox):
            top = None
            for i in inbox[k]:
                mv = next(found)
                key = self._rank(mv[0], i, k)
                if mv[0] > self.tol and (top is None or key > top[0]):
                    top = (key, i, mv)
            if top is None:
                continue
            key, i, mv = top
            own = proposals.get(k)
            if own is not None and not (key > own[1] or (own[0] == i and k < i)):
                continue
            self.acceptor_of[k] = i
            if self._send(rep):  # accept: the chosen move
                accepts[i] = (k, mv)
        return accepts

    def _confirm(self, accepts: dict[int, tuple[int, Move]], rep: RoundReport) -> None:
        for i in sorted(accepts):
            k, mv = accepts[i]
            if i in self.acceptor_of:  # i accepted someone else: stay silent, trade aborted
                continue
            tid = self._next_tid
            self._next_tid += 1
            if self._send(rep):  # confirm i -> k: k decides
                self._commit(i, k, mv, tid, rep)
                if self.reliable:
                    self._learn(i, tid)
                elif self._send(rep):  # ack k -> i
                    self._learn(i, tid)
                else:
                    self.doubt[i] = (k, tid)
            else:
                self.log[tid] = (False, k, (), -1, ())
                if not self.reliable:
                    self.doubt[i] = (k, tid)

    def _commit(self, i: int, k: int, mv: Move, tid: int, rep) -> None:
        gain, kind, *where = mv
        lo, hi = min(i, k), max(i, k)
        new_lo, new_hi = apply_move(self.routes[lo], self.routes[hi], kind, *where)
        new_lo = reorder_route(self.problem, lo, new_lo, self.tol, self._hk)
        new_hi = reorder_route(self.problem, hi, new_hi, self.tol, self._hk)
        self.routes[lo], self.routes[hi] = new_lo, new_hi
        self.version[lo] += 1
        self.version[hi] += 1
        self.cache[k][i] = (self.version[i], tuple(self.routes[i]))
        self.owe[k] = set(self.nbrs[k]) - {i}
        self.log[tid] = (True, k, tuple(self.routes[k]), self.version[k], tuple(self.routes[i]))
        rec = TradeRecord(self.rounds, i, k, MOVE_KINDS[kind], gain)
        self.trades.append(rec)
        rep.trades.append(rec)

    def info(self) -> dict[str, object]:
        """Phase-3 accounting for a result's ``info``."""
        return {
            "improve_status": self.status,
            "improve_rounds": self.rounds,
            "improve_messages": self.messages,
            "improve_delivered": self.delivered,
            "trades": len(self.trades),
            "cost_before_improve": self.initial_cost,
        }
