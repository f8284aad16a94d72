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
- **relocate**: a task leaves one route and is inserted where it adds least
  into the other, which must have room (``< L_t`` tasks);
- **swap**: one task of each route trade places;
- **2-opt\\***: the routes exchange their tails after a cut in each
  (``P[:a] + Q[b:]`` and ``Q[:b] + P[a:]``, capacity held), which includes
  handing a whole tail to the other agent.

A move is taken only when it lowers the pair's total distance by more than
``tol`` (``1e-9`` times the mission scale), evaluated with the rest of both
routes in order. The two new routes are then re-ordered as in ``route``
(which never lengthens them). Both sides of a pair evaluate it in the same
canonical order (lower agent first), so they compute bit-identical gains.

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
    "held_karp",
    "node_distances",
    "reorder_route",
]

IMPROVE_MODES = ("none", "route", "trade")
HELD_KARP_MAX = 10
MOVE_KINDS = ("relocate", "relocate", "swap", "tails")  # kinds 0-3 (0: lo->hi, 1: hi->lo)
TOL = 1e-9  # relative to the mission scale

Route = list[int]


# -- route re-ordering (local, no messages) -----------------------------------
@cache
def _masks_by_size(n: int) -> tuple[NDArray[np.int64], ...]:
    masks = np.arange(1 << n, dtype=np.int64)
    pop = np.array([bin(m).count("1") for m in range(1 << n)])
    return tuple(masks[pop == s] for s in range(n + 1))


def held_karp(d0: NDArray[np.float64], d: NDArray[np.float64]) -> tuple[float, list[int]]:
    """Shortest open path from a start through every task (exact DP over subsets).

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
        val = np.take_along_axis(cand, k[..., None], axis=2)[..., 0]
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


def reorder_route(problem: Problem, agent: int, route: Route, tol: float = 0.0) -> Route:
    """``route`` re-ordered: exact up to :data:`HELD_KARP_MAX` tasks, 2-opt/or-opt beyond.

    The input order is kept unless the new one is shorter by more than ``tol``,
    so re-ordering never lengthens a route.
    """
    n = len(route)
    if n <= 1:
        return list(route)
    old = _route_cost(problem, agent, route)
    if n <= HELD_KARP_MAX:
        idx = np.asarray(route, dtype=np.intp)
        d0 = problem.agent_task_dist[agent, idx]
        d = problem.task_task_dist[np.ix_(idx, idx)]
        _, order = held_karp(d0, d)
        new = [int(route[j]) for j in order]
    else:
        new = _local_search_order(problem, agent, route, tol)
    return new if _route_cost(problem, agent, new) < old - tol else list(route)


# -- the pair move set, vectorised over pairs ------------------------------------
def best_pair_moves(
    problem: Problem,
    lo: NDArray[np.intp],
    hi: NDArray[np.intp],
    routes_lo: list[tuple[int, ...]],
    routes_hi: list[tuple[int, ...]],
    dn: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """Best relocate / swap / 2-opt* move of each pair ``(lo[e], hi[e])``.

    ``dn`` is :func:`node_distances` of the problem (computed when omitted).
    Returns ``(gain, kind, x, y)`` per pair: the decrease of the pair's total
    distance (``-inf`` when no move is possible) and the move (see
    :func:`apply_move`). Ties go to the first move in the order relocate
    lo->hi, relocate hi->lo, swap, tails, then by position.
    """
    n_e = len(lo)
    if problem.n_tasks == 0 or n_e == 0:
        none = np.zeros(n_e, dtype=np.intp)
        return np.full(n_e, -np.inf), none, none.copy(), none.copy()
    n_a = problem.n_agents
    cap = problem.max_route_length
    w = 1 + max(max(map(len, routes_lo), default=0), max(map(len, routes_hi), default=0))
    # every route has a free slot: position ``len`` is the end
    P = np.full((n_e, w), -1, dtype=np.intp)
    Q = np.full((n_e, w), -1, dtype=np.intp)
    for e in range(n_e):
        P[e, : len(routes_lo[e])] = routes_lo[e]
        Q[e, : len(routes_hi[e])] = routes_hi[e]
    m = np.array([len(r) for r in routes_lo], dtype=np.intp)
    n = np.array([len(r) for r in routes_hi], dtype=np.intp)
    if dn is None:
        dn = node_distances(problem)
    dtt = problem.task_task_dist
    pos = np.arange(w)

    def prep(R: NDArray[np.intp], a: NDArray[np.intp], ln: NDArray[np.intp]):
        Rs = np.where(R >= 0, R, 0)
        pn = np.empty((n_e, w), dtype=np.intp)  # node before position q
        pn[:, 0] = a
        pn[:, 1:] = n_a + Rs[:, :-1]
        valid = pos[None] < ln[:, None]
        leg = np.where(valid, dn[pn, Rs], 0.0)
        nxt = np.zeros_like(Rs)
        nxt[:, :-1] = Rs[:, 1:]
        has_next = pos[None] + 1 < ln[:, None]
        leg_next = np.zeros_like(leg)
        leg_next[:, :-1] = leg[:, 1:]
        bridge = np.where(has_next, dn[pn, nxt], 0.0)
        save = np.where(valid, leg + leg_next - bridge, -np.inf)  # removing position q
        return Rs, pn, leg, nxt, has_next, leg_next, save

    Ps, pp, lp, np_, hnp, lnp, sp = prep(P, lo, m)
    Qs, pq, lq, nq, hnq, lnq, sq = prep(Q, hi, n)
    # into_q[e, q, p]: distance from the node before Q's position p to P[q]; and vice versa
    into_q = dn[pq[:, None, :], Ps[:, :, None]]  # (e, q, p)
    into_p = dn[pp[:, :, None], Qs[:, None, :]]  # (e, q, p)
    d_pq = dtt[Ps[:, :, None], Qs[:, None, :]]  # P[q] -> Q[p]
    pos_q = pos[None, None, :]
    pos_p = pos[None, :, None]
    m3, n3 = m[:, None, None], n[:, None, None]
    # relocate P[q] into Q at p (Q must have room)
    ins_q = into_q + np.where(pos_q < n3, d_pq - lq[:, None, :], 0.0)
    ok = (pos_p < m3) & (pos_q <= n3) & (n3 < cap)
    rel_pq = np.where(ok, sp[:, :, None] - ins_q, -np.inf)
    # relocate Q[p] into P at q: rel_qp[e, p, q] (p: task index in Q, q: position in P)
    ins_p = into_p + np.where(pos_p < m3, d_pq - lp[:, :, None], 0.0)  # (e, q, p)
    ok = (pos_q < n3) & (pos_p <= m3) & (m3 < cap)
    rel_qp = np.where(ok, sq[:, None, :] - ins_p, -np.inf).transpose(0, 2, 1)
    # swap P[q] <-> Q[p]
    new_p = into_p + np.where(hnp[:, :, None], dtt[Qs[:, None, :], np_[:, :, None]], 0.0)
    new_q = into_q + np.where(hnq[:, None, :], dtt[Ps[:, :, None], nq[:, None, :]], 0.0)
    old = (lp + lnp)[:, :, None] + (lq + lnq)[:, None, :]
    ok = (pos_p < m3) & (pos_q < n3)
    swap = np.where(ok, old - new_p - new_q, -np.inf)
    # tails: cut P at a (0..m) and Q at b (0..n)
    new_t = np.where(pos_q < n3, into_p, 0.0) + np.where(pos_p < m3, into_q, 0.0)
    old_t = lp[:, :, None] + lq[:, None, :]
    ok = (pos_p <= m3) & (pos_q <= n3) & ~((pos_p == m3) & (pos_q == n3))
    ok &= (pos_p + n3 - pos_q <= cap) & (pos_q + m3 - pos_p <= cap)
    tails = np.where(ok, old_t - new_t, -np.inf)
    allm = np.stack([rel_pq, rel_qp, swap, tails], axis=1).reshape(n_e, -1)
    best = np.argmax(allm, axis=1)
    gain = allm[np.arange(n_e), best]
    kind, rest = np.divmod(best, w * w)
    x, y = np.divmod(rest, w)
    return gain, kind, x, y


def node_distances(problem: Problem) -> NDArray[np.float64]:
    """Distances from every node (agents ``0..n_a-1``, then tasks) to every task."""
    return np.vstack([problem.agent_task_dist, problem.task_task_dist])


def apply_move(
    p: tuple[int, ...] | Route, q: tuple[int, ...] | Route, kind: int, x: int, y: int
) -> tuple[Route, Route]:
    """The two routes after move ``(kind, x, y)`` of :func:`best_pair_moves`.

    kind 0: ``p[x]`` moves into ``q`` at position ``y``; kind 1: ``q[x]`` into
    ``p`` at ``y``; kind 2: ``p[x]`` and ``q[y]`` swap; kind 3: tails after
    cuts ``x`` in ``p`` and ``y`` in ``q`` are exchanged.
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
        self._memo: dict[tuple, tuple[float, int, int, int]] = {}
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
    ) -> list[tuple[float, int, int, int]]:
        """Best move of each ``(a, route_a, b, route_b)`` (memoised by content)."""
        keys = [(a, ra, b, rb) if a < b else (b, rb, a, ra) for a, ra, b, rb in pairs]
        todo = list(dict.fromkeys(k for k in keys if k not in self._memo))
        if todo:
            gain, kind, x, y = best_pair_moves(
                self.problem,
                np.array([k[0] for k in todo], dtype=np.intp),
                np.array([k[2] for k in todo], dtype=np.intp),
                [k[1] for k in todo],
                [k[3] for k in todo],
                self._dn,
            )
            for j, k in enumerate(todo):
                self._memo[k] = (float(gain[j]), int(kind[j]), int(x[j]), int(y[j]))
        return [self._memo[k] for k in keys]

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
        best: dict[int, tuple[tuple, int, tuple[float, int, int, int]]] = {}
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
    ) -> dict[int, tuple[int, tuple[float, int, int, int]]]:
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
        accepts: dict[int, tuple[int, tuple[float, int, int, int]]] = {}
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

    def _confirm(
        self, accepts: dict[int, tuple[int, tuple[float, int, int, int]]], rep: RoundReport
    ) -> None:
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

    def _commit(self, i: int, k: int, mv: tuple[float, int, int, int], tid: int, rep) -> None:
        gain, kind, x, y = mv
        lo, hi = min(i, k), max(i, k)
        new_lo, new_hi = apply_move(self.routes[lo], self.routes[hi], kind, x, y)
        new_lo = reorder_route(self.problem, lo, new_lo, self.tol)
        new_hi = reorder_route(self.problem, hi, new_hi, self.tol)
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
