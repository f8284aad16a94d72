"""Phase 3's protocol: the agents' propose / accept / confirm rounds (:class:`Improver`).

``route`` mode re-orders every route in one round and sends nothing;
``trade`` mode then runs the rounds below between neighbours of the
communication graph, each pair evaluated by
:func:`~mrta_opt.consensus.trading.scoring.score_pairs`.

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

7. **Group moves** (:mod:`~mrta_opt.consensus.trading.group`). Agents
   that took no part in steps 3-6 this round and are not in doubt look for a
   cycle or chain among themselves and two neighbours (as coordinator, from
   their caches), or, in ``search`` mode and without one, for a shorter
   allocation of their neighbourhood; a coordinator proposes it to the other
   members, each votes for at most one, and the coordinator commits when it
   holds every vote.

**Budget** (``messages``): each agent holds an even share of it and sends
nothing once the share is spent; it proposes or accepts a trade only when
its share covers its remaining messages in it. A message held back is
neither counted nor delivered: for the protocol it is a lost message, which
it already tolerates.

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
from typing import NamedTuple

import numpy as np

from mrta_opt.consensus.graphs import CommGraph
from mrta_opt.consensus.trading.chains import GroupMove, RouteBlock, coordinator_table
from mrta_opt.consensus.trading.group import GroupDecision, GroupSteps
from mrta_opt.consensus.trading.moves import MOVE_KINDS, Move, apply_move, node_distances
from mrta_opt.consensus.trading.options import IMPROVE_MODES, check_improve_options
from mrta_opt.consensus.trading.reorder import HeldKarpMemo, Route, reorder_route, route_cost
from mrta_opt.consensus.trading.scoring import REORDER_FLOOR, PairKey, score_pairs
from mrta_opt.consensus.trading.search import SEARCH_ATTEMPTS
from mrta_opt.problem import Problem

__all__ = [
    "IMPROVE_MODES",
    "TOL",
    "Improver",
    "RoundReport",
    "TradeRecord",
    "check_improve_options",
]

TOL = 1e-9  # relative to the mission scale

Rank = tuple[float, int, int]
"""How proposals compare: the gain, then the lower pair of indices."""


class _Proposal(NamedTuple):
    partner: int  # the neighbour proposed to
    rank: Rank
    delivered: bool


class _Decision(NamedTuple):
    """An acceptor's log entry for one trade: what it decided, and its route then."""

    committed: bool
    acceptor: int
    route: tuple[int, ...]
    version: int


@dataclass(frozen=True)
class TradeRecord:
    """A committed trade: who proposed, who accepted, which move, its gain.

    A group move (``kind`` ``"cycle"``, ``"chain"`` or ``"search"``) has its
    coordinator as both proposer and acceptor and lists every agent whose
    route changed in ``members``; a pair trade has ``members == (lo, hi)``.
    """

    round: int
    proposer: int
    acceptor: int
    kind: str
    gain: float
    members: tuple[int, ...] = ()


@dataclass
class RoundReport:
    """What one phase-3 round did (the engine turns it into a ``TradeStepResult``)."""

    messages: int = 0
    delivered: int = 0
    trades: list[TradeRecord] = field(default_factory=list)
    quiet: bool = False
    blocked: bool = False  # a message was not sent: its sender's share of the budget was spent
    searching: int = 0  # agents that searched in vain and will search again


class Improver(GroupSteps):
    """Phase 3 on one world: agents' routes, caches, protocol state and accounting.

    Parameters
    ----------
    problem : Problem
        The world.
    graph : CommGraph
        Who hears whom.
    routes : sequence of sequence of int
        A valid allocation (the result of consensus).
    mode : {"route", "trade", "search"}
        Re-order own routes only; also trade with neighbours (pairs, and
        cycles and chains among three when ``chains``); or also, once an
        agent has no improving move, search its neighbourhood by
        ruin-and-recreate (:mod:`~mrta_opt.consensus.trading.search`).
    rng : numpy.random.Generator
        Draws the message losses (the engine's generator).
    drop_prob : float
        Probability that a message is lost.
    scale : float
        Mission scale (the engine passes :attr:`mrta_opt.problem.Problem.diagonal`,
        the diagonal of the mission area's bounding box); the improvement
        threshold is ``1e-9 * scale`` and candidate moves are taken down to a
        raw gain of ``-REORDER_FLOOR * scale``.
    chains : bool
        Whether cycles and chains among three agents are traded
        (:mod:`~mrta_opt.consensus.trading.chains`).
    chain_tasks : int
        Ejection chains hand on up to this many tasks (``chain_tasks + 1``
        agents; 2: only the chains among three).
    messages : int, optional
        Phase-3 message budget, split evenly among the agents (the first
        ``messages % n_agents`` get one more): an agent sends nothing once its
        share is spent, and starts a trade only when its share covers its
        part of it. ``None``: no budget.
    seed : int, optional
        Seed of the search's draws (with ``(round, agent)``; default 0).
    attempts : int
        Ruin-and-recreate steps per search (``"search"``).
    patience : int
        Searches an agent runs on an unchanged neighbourhood before it gives up on it.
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
        *,
        chains: bool = True,
        chain_tasks: int = 4,
        messages: int | None = None,
        seed: int | None = None,
        attempts: int = SEARCH_ATTEMPTS,
        patience: int = 3,
    ) -> None:
        if mode not in ("route", "trade", "search"):
            raise ValueError(f"Improver mode must be 'route', 'trade' or 'search', got {mode!r}")
        self.problem = problem
        self.mode = mode
        self.rng = rng
        self.drop_prob = float(drop_prob)
        self.reliable = self.drop_prob == 0.0
        self.tol = TOL * float(scale)
        self.floor = -REORDER_FLOOR * float(scale)
        n_a = problem.n_agents
        self.routes: list[Route] = [list(r) for r in routes]
        self.nbrs: list[list[int]] = [[int(k) for k in row if k >= 0] for row in graph.neighbours]
        self._nbr_set = [set(row) for row in self.nbrs]
        self.version = [0] * n_a
        self.cache: list[dict[int, tuple[int, tuple[int, ...]]]] = [{} for _ in range(n_a)]
        self.owe: list[set[int]] = [set() for _ in range(n_a)]
        self.doubt: list[tuple[int, int] | None] = [None] * n_a
        self.log: dict[int, _Decision | GroupDecision] = {}
        self._next_tid = 0
        self._memo: dict[PairKey, Move] = {}
        self._hk: HeldKarpMemo = {}
        self._dn = node_distances(problem)
        self.acceptor_of: dict[int, int] = {}
        self.rounds = 0
        self.messages = 0
        self.delivered = 0
        self.trades: list[TradeRecord] = []
        self.quiet = False
        self.blocked = False
        self.chains = bool(chains)
        self.chain_tasks = int(chain_tasks)
        self.budget = messages
        share, extra = divmod(messages, n_a) if messages is not None else (0, 0)
        self.allowance: list[float] = (
            [float(share + (a < extra)) for a in range(n_a)]
            if messages is not None
            else [np.inf] * n_a
        )
        self.seed = 0 if seed is None else int(seed)
        self.attempts = int(attempts)
        self.patience = int(patience)
        self._coord = coordinator_table(self.nbrs)
        self._blocks: dict[tuple[int, tuple[int, ...]], RouteBlock] = {}
        self._searched: dict[tuple[int, tuple[tuple[int, ...], ...]], int] = {}
        self.group_trades = 0
        self.initial_cost = self.cost()
        self.best_cost = self.initial_cost

    # -- accounting -----------------------------------------------------------
    def cost(self) -> float:
        """Total distance of the current (decided) allocation."""
        return float(sum(route_cost(self.problem, a, r) for a, r in enumerate(self.routes)))

    @property
    def status(self) -> str:
        """After a quiet round ``"local_optimum"``, or ``"message_cap"`` if a
        message was held back by the budget in it; else ``"round_cap"``."""
        if not self.quiet:
            return "round_cap"
        return "message_cap" if self.blocked else "local_optimum"

    def _can(self, i: int, n: int) -> bool:
        """Agent ``i``'s share of the budget covers ``n`` more messages."""
        return self.allowance[i] >= n

    def _send(self, rep: RoundReport, sender: int) -> bool:
        """Count one message of ``sender``; return whether it is delivered.

        A message its sender's budget share does not cover is not sent (not
        counted, not delivered) and marks the round ``blocked``.
        """
        if self.allowance[sender] < 1:
            rep.blocked = True
            return False
        self.allowance[sender] -= 1
        rep.messages += 1
        self.messages += 1
        if not self.reliable and self.rng.random() < self.drop_prob:
            return False
        rep.delivered += 1
        self.delivered += 1
        return True

    # -- pair evaluation -------------------------------------------------------------
    def _evaluate(self, pairs: list[PairKey]) -> list[Move]:
        """Best move of each ``(a, route_a, b, route_b)`` (memoised by content)."""
        keys = [(a, ra, b, rb) if a < b else (b, rb, a, ra) for a, ra, b, rb in pairs]
        todo = list(dict.fromkeys(k for k in keys if k not in self._memo))
        if todo:
            found = score_pairs(self.problem, todo, self._dn, self.floor, self.tol, self._hk)
            self._memo.update(zip(todo, found))
        return [self._memo[k] for k in keys]

    def _rank(self, gain: float, a: int, b: int) -> Rank:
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
            if self.mode != "route":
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
        if self.chains or self.mode == "search":
            busy = set(proposals) | set(self.acceptor_of)
            busy |= {i for i, d in enumerate(self.doubt) if d is not None}
            self._group_step(rep, busy)
        self.quiet = rep.messages == 0 and not rep.searching
        self.blocked = rep.blocked
        rep.quiet = self.quiet
        self.best_cost = min(self.best_cost, self.cost())
        return rep

    def _resolve_doubts(self, rep: RoundReport) -> None:
        """Step 1: each proposer in doubt queries its partner's decision log."""
        for i, d in enumerate(self.doubt):
            if d is None:
                continue
            k, tid = d
            if self._send(rep, i) and self._send(rep, k):  # query to the partner, its answer
                self._learn(i, tid)

    def _learn(self, i: int, tid: int) -> None:
        """Proposer (or group member) ``i`` learns the decision on trade ``tid``."""
        d = self.log[tid]
        self.doubt[i] = None
        if isinstance(d, GroupDecision):
            if d.committed:
                for k, msg in d.routes.items():
                    if k != i and k in self._nbr_set[i]:
                        if self.cache[i].get(k, (-1,))[0] < msg[0]:
                            self.cache[i][k] = msg
                self.owe[i] = set(self.nbrs[i]) - set(d.routes)
            return
        if d.committed:
            k = d.acceptor
            if self.cache[i].get(k, (-1,))[0] < d.version:
                self.cache[i][k] = (d.version, d.route)
            self.owe[i] = set(self.nbrs[i]) - {k}

    def _updates(self, rep: RoundReport) -> None:
        """Step 2: every agent sends its current route to the neighbours that lack it."""
        for i in range(self.problem.n_agents):
            if self.doubt[i] is not None or not self.owe[i]:
                continue
            msg = (self.version[i], tuple(self.routes[i]))
            for k in sorted(self.owe[i]):
                if self._send(rep, i):
                    if self.cache[k].get(i, (-1,))[0] < msg[0]:
                        self.cache[k][i] = msg
                    if self.reliable or self._send(rep, k):  # ack on lossy links
                        self.owe[i].discard(k)

    def _propose(self, rep: RoundReport) -> dict[int, _Proposal]:
        """Step 3: each free agent's best move from what it knows; returns the proposals sent."""
        asks = []
        for i in range(self.problem.n_agents):
            if self.doubt[i] is not None or not self._can(i, 2):  # propose, then confirm
                continue
            mine = tuple(self.routes[i])
            for k, (_, rk) in self.cache[i].items():
                asks.append((i, mine, k, rk))
        found = self._evaluate(asks)
        best: dict[int, tuple[Rank, int]] = {}
        for (i, _, k, _), mv in zip(asks, found):
            if mv.gain <= self.tol:
                continue
            key = self._rank(mv.gain, i, k)
            if i not in best or key > best[i][0]:
                best[i] = (key, k)
        sent = {}
        for i in sorted(best):
            key, k = best[i]
            delivered = self._send(rep, i)  # proposal: the move, i's start and route
            sent[i] = _Proposal(k, key, delivered)
        return sent

    def _accept(
        self, proposals: dict[int, _Proposal], rep: RoundReport
    ) -> dict[int, tuple[int, Move]]:
        """Step 4: each acceptor picks one proposal; returns {proposer: (acceptor, move)}."""
        inbox: dict[int, list[int]] = {}
        for i, (k, _, delivered) in proposals.items():
            if delivered and self.doubt[k] is None and self._can(k, 1 if self.reliable else 2):
                inbox.setdefault(k, []).append(i)
        asks = [
            (k, tuple(self.routes[k]), i, tuple(self.routes[i]))
            for k in sorted(inbox)
            for i in inbox[k]
        ]
        found = iter(self._evaluate(asks))
        accepts: dict[int, tuple[int, Move]] = {}
        for k in sorted(inbox):
            top: tuple[Rank, int, Move] | None = None
            for i in inbox[k]:
                mv = next(found)
                key = self._rank(mv.gain, i, k)
                if mv.gain > self.tol and (top is None or key > top[0]):
                    top = (key, i, mv)
            if top is None:
                continue
            key, i, mv = top
            own = proposals.get(k)
            if own is not None and not (key > own.rank or (own.partner == i and k < i)):
                continue
            self.acceptor_of[k] = i
            if self._send(rep, k):  # accept: the chosen move
                accepts[i] = (k, mv)
        return accepts

    def _confirm(self, accepts: dict[int, tuple[int, Move]], rep: RoundReport) -> None:
        """Steps 5 and 6: proposers confirm, acceptors decide, and acknowledge on lossy links."""
        for i in sorted(accepts):
            k, mv = accepts[i]
            if i in self.acceptor_of:  # i accepted someone else: stay silent, trade aborted
                continue
            tid = self._next_tid
            self._next_tid += 1
            if self._send(rep, i):  # confirm i -> k: k decides
                self._commit(i, k, mv, tid, rep)
                if self.reliable:
                    self._learn(i, tid)
                elif self._send(rep, k):  # ack k -> i
                    self._learn(i, tid)
                else:
                    self.doubt[i] = (k, tid)
            else:
                self.log[tid] = _Decision(False, k, (), -1)
                if not self.reliable:
                    self.doubt[i] = (k, tid)

    def _commit(self, i: int, k: int, mv: Move, tid: int, rep: RoundReport) -> None:
        """Acceptor ``k`` commits proposer ``i``'s trade: both routes change and re-order."""
        lo, hi = min(i, k), max(i, k)
        new_lo, new_hi = apply_move(self.routes[lo], self.routes[hi], *mv[1:])
        new_lo = reorder_route(self.problem, lo, new_lo, self.tol, self._hk)
        new_hi = reorder_route(self.problem, hi, new_hi, self.tol, self._hk)
        self.routes[lo], self.routes[hi] = new_lo, new_hi
        self.version[lo] += 1
        self.version[hi] += 1
        self.cache[k][i] = (self.version[i], tuple(self.routes[i]))
        self.owe[k] = set(self.nbrs[k]) - {i}
        self.log[tid] = _Decision(True, k, tuple(self.routes[k]), self.version[k])
        rec = TradeRecord(self.rounds, i, k, MOVE_KINDS[mv.kind], mv.gain, (lo, hi))
        self.trades.append(rec)
        rep.trades.append(rec)

    def record_group(self, mv: GroupMove, rep: RoundReport) -> None:
        """Log a committed group move (``TradeRecord`` with the coordinator as both ends)."""
        rec = TradeRecord(self.rounds, mv.coordinator, mv.coordinator, mv.kind, mv.gain, mv.members)
        self.trades.append(rec)
        rep.trades.append(rec)
        self.group_trades += 1

    def info(self) -> dict[str, object]:
        """Phase-3 accounting for a result's ``info``."""
        return {
            "improve_status": self.status,
            "improve_rounds": self.rounds,
            "improve_messages": self.messages,
            "improve_delivered": self.delivered,
            "trades": len(self.trades),
            "group_trades": self.group_trades,
            "cost_before_improve": self.initial_cost,
        }
