"""Phase 3's group commit: moves among three or more agents, one coordinator each.

A group move (:class:`~mrta_opt.consensus.trading.chains.GroupMove`: a
cycle, a chain, or a ruin-and-recreate result) changes the routes of several
agents at once. Its *coordinator* found it from its own route and the
routes its neighbours sent it, and it runs the commit, after the pair
trades of the round, among agents that took no part in them:

1. **Propose.** The coordinator sends each other member the move (its old and
   new route of every member, task indices only): ``members - 1`` messages.
2. **Vote.** A member not in doubt and not trading in a pair this round votes
   *yes* for at most one proposal: the best ranked (gain, then the lower
   coordinator) among those whose old route of it is its current route. A
   member that coordinates a move of its own votes only for a proposal that
   ranks above it, and then drops its own. One message per vote.
3. **Decide.** A coordinator that holds a *yes* from every member, and voted
   for nobody else, commits: every member's route becomes its new route (the
   decided allocation). It sends each member ``commit`` with the new routes.
   Any missing vote aborts the move, and nothing changes.
4. **Doubt** (lossy links only). A member that voted and holds no commit by
   the end of the round cannot tell a lost commit from an abort: it is *in
   doubt*, frozen, and queries the coordinator's decision log next round (as
   a pair proposer does). On reliable links no commit means aborted.

Each agent takes part in at most one move per round (one vote, and a
coordinator that votes elsewhere drops its own), so committed moves are
disjoint and each is applied to the routes it was computed on: a lost
message never loses or duplicates a task, and the cost falls by the gain.
With reliable links the best-ranked move of the network always commits, so
every round with a proposal lowers the cost.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from mrta_opt.consensus.trading.chains import GroupMove, RouteBlock, group_moves, route_block
from mrta_opt.consensus.trading.search import (
    SEARCH_NEAR,
    nearest_neighbours,
    neighbourhood_search,
)

__all__ = ["GroupDecision", "GroupSteps", "group_rank", "run_group_commit"]


class GroupDecision(NamedTuple):
    """A coordinator's log entry: committed or not, and the members' routes then."""

    committed: bool
    coordinator: int
    routes: dict[int, tuple[int, tuple[int, ...]]]  # member -> (version, route)


def group_rank(mv: GroupMove) -> tuple[float, int]:
    """How group proposals compare: the gain, then the lower coordinator."""
    return (mv.gain, -mv.coordinator)


def run_group_commit(imp, moves: dict[int, GroupMove], rep, busy: set[int]) -> list[GroupMove]:
    """Steps 1-4 for the coordinators' ``moves`` on Improver ``imp``; returns those committed.

    ``busy``: agents that took part in a pair trade this round (they vote for
    nothing). Every message goes through ``imp._send``.
    """
    inbox: dict[int, list[int]] = {}
    for c in sorted(moves):
        for m in moves[c].members:
            if m != c and imp._send(rep, c):  # propose
                inbox.setdefault(m, []).append(c)
    votes: dict[int, set[int]] = {}
    voted_for: dict[int, int] = {}
    for m in sorted(inbox):
        if m in busy or imp.doubt[m] is not None:
            continue
        mine = tuple(imp.routes[m])
        ok = [c for c in inbox[m] if moves[c].old[moves[c].members.index(m)] == mine]
        if not ok:
            continue
        c = max(ok, key=lambda c: group_rank(moves[c]))
        own = moves.get(m)
        if own is not None and group_rank(own) > group_rank(moves[c]):
            continue
        voted_for[m] = c
        if imp._send(rep, m):  # vote
            votes.setdefault(c, set()).add(m)
    done = []
    for c in sorted(moves):
        mv = moves[c]
        others = {m for m in mv.members if m != c}
        tid = imp._next_tid
        imp._next_tid += 1
        committed = (
            c not in voted_for
            and votes.get(c, set()) == others
            and all(tuple(imp.routes[m]) == o for m, o in zip(mv.members, mv.old))
        )
        if committed:
            for m, new in zip(mv.members, mv.new):
                imp.routes[m] = list(new)
                imp.version[m] += 1
            routes = {m: (imp.version[m], tuple(imp.routes[m])) for m in mv.members}
            imp.log[tid] = GroupDecision(True, c, routes)
            for m in others:
                imp.cache[c][m] = routes[m]
            imp.owe[c] = set(imp.nbrs[c]) - others
            imp.record_group(mv, rep)
            done.append(mv)
        else:
            imp.log[tid] = GroupDecision(False, c, {})
        for m in sorted(others):
            if voted_for.get(m) != c:
                continue
            if committed and imp._send(rep, c):  # commit, with the new routes
                imp._learn(m, tid)
            elif not imp.reliable:
                imp.doubt[m] = (c, tid)
    return done


class GroupSteps:
    """The group-move part of a Phase-3 round (mixed into ``Improver``).

    It reads the improver's routes, caches, versions and budget shares, and
    sends every message through its ``_send``.
    """

    problem: Any
    routes: list[list[int]]
    version: list[int]
    cache: list[dict[int, tuple[int, tuple[int, ...]]]]
    nbrs: list[list[int]]
    doubt: list[tuple[int, int] | None]
    mode: str
    chains: bool
    chain_tasks: int
    tol: float
    rounds: int
    seed: int
    attempts: int
    patience: int
    trades: list[Any]
    group_trades: int
    _coord: Any
    _hk: Any
    _dn: Any
    _blocks: dict[tuple[int, tuple[int, ...]], RouteBlock]
    _searched: dict[tuple[int, tuple[tuple[int, tuple[int, ...]], ...]], int]

    def _can(self, i: int, n: int) -> bool:  # pragma: no cover - Improver's
        raise NotImplementedError

    def _send(self, rep: Any, sender: int) -> bool:  # pragma: no cover - Improver's
        raise NotImplementedError

    def _block(self, a: int, route: tuple[int, ...]) -> RouteBlock:
        key = (a, route)
        b = self._blocks.get(key)
        if b is None:
            b = self._blocks[key] = route_block(self.problem, self._dn, a, route)
        return b

    def _view(self, i: int) -> dict[int, tuple[int, ...]]:
        """The routes agent ``i`` knows: its own and its neighbours' as they sent them."""
        view = {k: rk for k, (_, rk) in self.cache[i].items()}
        view[i] = tuple(self.routes[i])
        return view

    def _group_moves(self, free: list[int]) -> dict[int, GroupMove]:
        """Each free agent's best cycle or chain, from what it knows.

        A view is the set of routes an agent knows, each with its version;
        agents with the same view (on a complete graph with reliable links,
        all of them) are evaluated together, as a group's move depends only
        on its members' routes and the coordinator table keeps each agent to
        groups of its neighbours.
        """
        by_view: dict[frozenset[tuple[int, int]], list[int]] = {}
        for i in free:
            key = frozenset(
                [(i, self.version[i]), *((k, v) for k, (v, _) in self.cache[i].items())]
            )
            by_view.setdefault(key, []).append(i)
        out: dict[int, GroupMove] = {}
        for who in by_view.values():
            view = self._view(who[0])
            blocks = {a: self._block(a, r) for a, r in view.items()}
            found = group_moves(
                self.problem, view, blocks, self._coord, who, self.tol, self._hk, self.chain_tasks
            )
            out.update((c, mv) for c, mv in found.items() if c in who)
        return out

    def _search_moves(self, free: list[int], rep: Any) -> dict[int, GroupMove]:
        """Neighbourhood searches of the free agents without another move (``"search"``).

        An agent searches a neighbourhood (its route and its nearest
        neighbours' routes, as it knows them) at most ``patience`` times
        while none of those routes changes; ``rep.searching`` counts the
        agents that searched in vain and may search again.
        """
        out = {}
        for i in free:
            view = self._view(i)
            near = nearest_neighbours(self.problem, i, view, SEARCH_NEAR)
            key = (i, tuple((k, view[k]) for k in (i, *near)))
            done = self._searched.get(key, 0)
            if done >= self.patience:
                continue
            rng = np.random.default_rng((self.seed, self.rounds, i))
            mv = neighbourhood_search(
                self.problem, i, view, rng, self.tol, self._hk, self.attempts, near
            )
            if mv is None:
                self._searched[key] = done + 1
                rep.searching += done + 1 < self.patience
            else:
                out[i] = mv
        return out

    def _group_step(self, rep: Any, busy: set[int]) -> None:
        """Group moves among the agents that took no part in a pair trade this round."""
        free = [
            i
            for i in range(self.problem.n_agents)
            if i not in busy and self.doubt[i] is None and self._can(i, 1)
        ]
        if not free:
            return
        moves = self._group_moves(free) if self.chains else {}
        if self.mode == "search":
            moves.update(self._search_moves([i for i in free if i not in moves], rep))
        moves = {c: mv for c, mv in moves.items() if self._can(c, 2 * (len(mv.members) - 1))}
        if moves:
            run_group_commit(self, moves, rep, busy)
