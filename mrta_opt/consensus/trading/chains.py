"""Group moves among three agents: cyclic transfers and ejection chains.

Pairwise moves stall where capacity binds: a full route can take a task only
by giving one back, and the best partner for the task it gives may be a
third agent. The group moves here involve three agents ``A``, ``B``, ``C``:

- **cycle**: ``x`` goes from ``A`` to ``B``, ``y`` from ``B`` to ``C`` and
  ``z`` from ``C`` back to ``A``; every route keeps its length;
- **chain** (ejection chain): ``x`` goes from ``A`` to ``B``, which hands
  ``y`` on to ``C``; ``C`` needs room (it may be idle), ``A`` ends one task
  shorter.

Every received task enters its new route where it adds least, with the
task it replaces already gone (the SWAP* precomputation of
:mod:`~mrta_opt.consensus.trading.moves`, here for every task of the world
into one route: :func:`route_block`). The raw gain of a move is therefore
exact for the routes :func:`apply_group` builds; the best
:data:`GROUP_CANDIDATES` of each coordinator are then scored with their new
routes re-ordered (as pairs are), and a commit installs exactly the scored
routes, so the team's distance falls by the score.

Who evaluates what: a move is evaluated only by its *coordinator*, the
lowest-index member linked to both others (:func:`coordinator_table`), from
its own route and its neighbours' routes as they sent them; it is a
function of the three routes alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from mrta_opt.consensus.trading.reorder import HeldKarpMemo, reorder_route, route_cost
from mrta_opt.problem import Problem

__all__ = [
    "GROUP_CANDIDATES",
    "GROUP_KINDS",
    "GroupMove",
    "RawGroupMove",
    "RouteBlock",
    "apply_group",
    "coordinator_table",
    "group_moves",
    "raw_group_moves",
    "route_block",
]

GROUP_KINDS = ("cycle", "chain", "search")
"""The kinds of group moves (``TradeRecord.kind``)."""
GROUP_CANDIDATES = 2  # raw candidates per coordinator scored on re-ordered routes
GROUP_REORDER_MAX = 8  # new routes longer than this are not re-ordered when scoring


@dataclass(frozen=True)
class GroupMove:
    """New routes for a group of agents, proposed by its coordinator.

    Attributes
    ----------
    gain : float
        Decrease of the members' total distance (new routes as given).
    kind : str
        ``"cycle"``, ``"chain"`` or ``"search"`` (a ruin-and-recreate result).
    coordinator : int
        The member that proposes and decides.
    members : tuple of int
        The agents whose routes change, increasing.
    old, new : tuple of tuple of int
        Each member's route before and after, aligned with ``members``.
    """

    gain: float
    kind: str
    coordinator: int
    members: tuple[int, ...]
    old: tuple[tuple[int, ...], ...]
    new: tuple[tuple[int, ...], ...]


class RouteBlock(NamedTuple):
    """What one route offers to group moves (every task ``t`` of the world).

    ``save[y]``: decrease of the route's length when its ``y``-th task leaves;
    ``ins[t]``: cheapest insertion of ``t`` into the whole route (``inf``
    when the route is full); ``insw[t, y]``: cheapest insertion of ``t`` into
    the route without its ``y``-th task.
    """

    save: NDArray[np.float64]
    ins: NDArray[np.float64]
    insw: NDArray[np.float64]


def route_block(
    problem: Problem, dn: NDArray[np.float64], agent: int, route: tuple[int, ...]
) -> RouteBlock:
    """:class:`RouteBlock` of ``agent``'s ``route`` (``dn``: node-to-task distances)."""
    n, n_t, n_a = len(route), problem.n_tasks, problem.n_agents
    r = np.array(route, dtype=np.intp)
    prev = np.empty(n + 1, dtype=np.intp)
    prev[0] = agent
    prev[1:] = n_a + r
    head = dn[prev].T  # (T, n+1): previous node -> t
    leg = dn[prev[:n], r]
    tail = np.zeros((n_t, n + 1))
    tail[:, :n] = problem.task_task_dist[:, r] - leg[None]
    insm = head + tail  # insertion of t before position pos (pos = n: at the end)
    full = n >= problem.route_limits[agent]  # each agent's own capacity
    ins = np.full(n_t, np.inf) if full else insm.min(axis=1)
    if n == 0:
        return RouteBlock(np.zeros(0), ins, np.zeros((n_t, 0)))
    has_next = np.arange(n) + 1 < n
    r_next = np.where(has_next, np.append(r[1:], 0), 0)
    bridge = np.where(has_next, dn[prev[:n], r_next], 0.0)
    save = leg + np.append(leg[1:], 0.0) - bridge
    gap = head[:, :n] + np.where(has_next[None], problem.task_task_dist[:, r_next] - bridge, 0.0)
    pre = np.full((n_t, n), np.inf)
    pre[:, 1:] = np.minimum.accumulate(insm[:, : n - 1], axis=1)  # min over pos < y
    suf = np.full((n_t, n + 3), np.inf)
    suf[:, : n + 1] = np.minimum.accumulate(insm[:, ::-1], axis=1)[:, ::-1]
    insw = np.minimum(gap, np.minimum(pre, suf[:, 2 : n + 2]))  # pos >= y + 2
    return RouteBlock(save, ins, insw)


def coordinator_table(neighbours: list[list[int]]) -> NDArray[np.intp]:
    """``table[a, b, c]``: the coordinator of a group ``{a, b, c}`` (``-1``: none).

    The lowest-index member linked to both others; ``-1`` when no member is
    (or the three are not distinct). Each agent needs only its neighbours'
    neighbour lists (sent with its hello) to read its own entries.
    """
    n_a = len(neighbours)
    adj = np.zeros((n_a, n_a), dtype=bool)
    for i, row in enumerate(neighbours):
        adj[i, row] = True
    a, b, c = np.ix_(np.arange(n_a), np.arange(n_a), np.arange(n_a))
    distinct = (a != b) & (b != c) & (a != c)
    table = np.full((n_a, n_a, n_a), n_a, dtype=np.intp)
    for who, o1, o2 in ((a, b, c), (b, a, c), (c, a, b)):
        ok = adj[who, o1] & adj[who, o2] & distinct
        table = np.where(ok, np.minimum(table, who), table)
    return np.where(table == n_a, -1, table)


def coord_adjacency(coord: NDArray[np.intp]) -> NDArray[np.bool_]:
    """The links of the graph, read back from its :func:`coordinator_table`.

    (Agents without a group of three, in graphs of fewer than three agents,
    read as unlinked; they take part in no group move anyway.)
    """
    n_a = len(coord)
    me = np.arange(n_a)[:, None, None]
    adj = (coord == me).any(axis=2)
    return adj | adj.T


def _cheapest_insert(problem: Problem, agent: int, route: list[int], t: int) -> list[int]:
    """``route`` with ``t`` where it adds least (the first such position)."""
    dat, dtt = problem.agent_task_dist, problem.task_task_dist
    best, where = np.inf, 0
    for pos in range(len(route) + 1):
        before = dat[agent, t] if pos == 0 else dtt[route[pos - 1], t]
        if pos < len(route):
            nxt = route[pos]
            old = dat[agent, nxt] if pos == 0 else dtt[route[pos - 1], nxt]
            add = before + dtt[t, nxt] - old
        else:
            add = before
        if add < best:
            best, where = add, pos
    return [*route[:where], t, *route[where:]]


def apply_group(
    problem: Problem, routes: dict[int, tuple[int, ...]], kind: str, tasks: tuple[int, ...],
    owners: tuple[int, ...],
) -> dict[int, tuple[int, ...]]:  # fmt: skip
    """The members' routes after a ``cycle`` or ``chain`` move (of any length).

    Parameters
    ----------
    problem : Problem
        The world.
    routes : dict
        Each member's route.
    kind : {"cycle", "chain"}
        The move.
    tasks : tuple of int
        ``(x_1, .., x_k)``, ``x_i`` held by ``owners[i-1]``.
    owners : tuple of int
        A cycle: ``(A_1, .., A_k)``; each ``x_i`` moves to ``A_{i+1}`` and
        ``x_k`` to ``A_1`` (``k = 3``: ``x`` from ``A`` to ``B``, ``y`` from
        ``B`` to ``C``, ``z`` from ``C`` to ``A``). A chain: ``(A_1, ..,
        A_k, Z)``; each ``x_i`` moves to the next owner, ``x_k`` to ``Z``,
        which needs room (``k = 2``: ``x`` from ``A`` to ``B``, ``y`` from
        ``B`` to ``C``).

    Returns
    -------
    dict
        The new route of every member; each received task sits where it
        adds least once the task its route gives away is gone.
    """
    out = {m: list(r) for m, r in routes.items()}
    k = len(tasks)
    if kind == "cycle":
        gives = {owners[i]: (tasks[i], tasks[i - 1]) for i in range(k)}
    elif kind == "chain":
        gives = {owners[0]: (tasks[0], None), owners[k]: (None, tasks[k - 1])}
        gives.update({owners[i]: (tasks[i], tasks[i - 1]) for i in range(1, k)})
    else:
        raise ValueError(f"unknown group move {kind!r}")
    for m, (out_task, in_task) in gives.items():
        if out_task is not None:
            out[m].remove(out_task)
        if in_task is not None:
            out[m] = _cheapest_insert(problem, m, out[m], in_task)
    return {m: tuple(r) for m, r in out.items()}


class RawGroupMove(NamedTuple):
    """A cycle or chain before re-ordering (see :func:`apply_group`)."""

    gain: float
    kind: str
    tasks: tuple[int, ...]
    owners: tuple[int, ...]
    coordinator: int


def raw_group_moves(
    problem: Problem,
    view: dict[int, tuple[int, ...]],
    blocks: dict[int, RouteBlock],
    coord: NDArray[np.intp],
    coordinators: list[int],
    tol: float,
    long_chains: int = 0,
) -> list[RawGroupMove]:
    """Every cycle and chain of raw gain above ``tol`` that one of ``coordinators`` coordinates.

    Parameters are those of :func:`group_moves`; ``long_chains`` (at least
    3) adds the best ejection chains of 3 .. ``long_chains`` tasks that end
    at each task (a longest-path recursion, not every chain). The gain is
    that of the routes :func:`apply_group` builds (before re-ordering).
    Sorted by coordinator, then decreasing gain, then cycles before chains,
    then task indices.
    """
    agents = sorted(view)
    tasks = [t for a in agents for t in view[a]]
    if len(agents) < 3 or not coordinators or not tasks:
        return []
    K = np.array(tasks, dtype=np.intp)
    own = np.array([a for a in agents for _ in view[a]], dtype=np.intp)
    S = np.concatenate([blocks[a].save for a in agents])
    M = np.concatenate([blocks[a].save[None, :] - blocks[a].insw[K] for a in agents], axis=1)
    M[own[:, None] == own[None, :]] = -np.inf
    ag = np.array(agents, dtype=np.intp)
    E = np.stack([-blocks[a].ins[K] for a in agents], axis=1)  # (k, agents)
    E[own[:, None] == ag[None, :]] = -np.inf
    wanted = np.zeros(problem.n_agents, dtype=bool)
    wanted[coordinators] = True
    adj = coord_adjacency(coord)
    found: list[RawGroupMove] = []
    # cycles: each has a rotation whose first term is its largest, so positive
    i, j = np.nonzero(M > 0)
    if len(i):
        G = M[i, j][:, None] + M[j] + M[:, i].T  # (pairs, k): x=K[i], y=K[j], z=K[k]
        ps, ks = np.nonzero(G > tol)
        co = coord[own[i[ps]], own[j[ps]], own[ks]]
        keep = co >= 0
        keep[keep] = wanted[co[keep]]
        for p, k, c in zip(ps[keep], ks[keep], co[keep]):
            tk = (int(K[i[p]]), int(K[j[p]]), int(K[k]))
            owners = (int(own[i[p]]), int(own[j[p]]), int(own[k]))
            found.append(RawGroupMove(float(G[p, k]), "cycle", tk, owners, int(c)))
    # chains: x from A to B, y from B to C (C has room)
    pair = S[:, None] + M  # (k, k)
    i, j = np.nonzero(pair + E.max(axis=1)[None, :] > tol)
    if len(i):
        H = pair[i, j][:, None] + E[j]  # (pairs, agents)
        H[own[i][:, None] == ag[None, :]] = -np.inf
        ps, cs = np.nonzero(H > tol)
        co = coord[own[i[ps]], own[j[ps]], ag[cs]]
        keep = co >= 0
        keep[keep] = wanted[co[keep]]
        for p, c, w in zip(ps[keep], cs[keep], co[keep]):
            tk = (int(K[i[p]]), int(K[j[p]]))
            owners = (int(own[i[p]]), int(own[j[p]]), int(ag[c]))
            found.append(RawGroupMove(float(H[p, c]), "chain", tk, owners, int(w)))
    if long_chains > 2:
        found += _long_chains(S, M, E, K, own, ag, adj, wanted, tol, long_chains)
    found.sort(key=lambda f: (f.coordinator, -f.gain, f.kind != "cycle", f.tasks, f.owners))
    return found


def _long_chains(S, M, E, K, own, ag, adj, wanted, tol, max_tasks) -> list[RawGroupMove]:
    """Ejection chains of 3 .. ``max_tasks`` tasks, by a longest-path recursion.

    ``V_j[y]``: the best gain of ``j`` tasks handed on along a path whose
    last task is ``y`` (``S`` of the first task plus the ``M`` terms), before
    ``y`` enters an agent with room (``E``). Each end ``y`` and length keeps
    its best path only; paths that visit an owner twice, or whose
    coordinator (the lowest member linked to all others) is not looking,
    are dropped. A chain of ``j`` tasks has ``j`` distinct owners and hands the last task
    to one more agent, so lengths beyond ``len(ag) - 1`` find nothing and are not tried.
    """
    out: list[RawGroupMove] = []
    V = S.copy()
    preds: list[np.ndarray] = []
    for j in range(2, min(max_tasks, len(ag) - 1) + 1):
        tot = V[:, None] + M
        pred = np.argmax(tot, axis=0)
        V = tot[pred, np.arange(len(K))]
        preds.append(pred)
        if j < 3:
            continue
        ends = np.nonzero(V + E.max(axis=1) > tol)[0]
        for y in ends:
            path = [int(y)]
            for pr in reversed(preds):
                path.append(int(pr[path[-1]]))
            path.reverse()
            owners = [int(own[t]) for t in path]
            if len(set(owners)) < len(owners):
                continue
            for c in np.argsort(-E[y], kind="stable")[:3]:
                z = int(ag[c])
                g = float(V[y] + E[y, c])
                if g <= tol or z in owners:
                    continue
                members = [*owners, z]
                co = [m for m in sorted(members) if all(adj[m, o] for o in members if o != m)]
                if co and wanted[co[0]]:
                    tk = tuple(int(K[t]) for t in path)
                    out.append(RawGroupMove(g, "chain", tk, (*owners, z), co[0]))
                break
    return out


def group_moves(
    problem: Problem,
    view: dict[int, tuple[int, ...]],
    blocks: dict[int, RouteBlock],
    coord: NDArray[np.intp],
    coordinators: list[int],
    tol: float,
    memo: HeldKarpMemo,
    long_chains: int = 0,
) -> dict[int, GroupMove]:
    """Each coordinator's best cycle or chain, scored on re-ordered routes.

    Parameters
    ----------
    problem : Problem
        The world.
    view : dict
        The routes a coordinator knows (its own and its neighbours'), by agent.
    blocks : dict
        :func:`route_block` of each route of ``view``.
    coord : ndarray
        :func:`coordinator_table` of the graph.
    coordinators : list of int
        The agents looking for a move (each must know every route of a
        group it coordinates; ``view`` may hold more).
    tol : float
        Smallest gain that counts.
    memo : dict
        Held-Karp orders (see :func:`~mrta_opt.consensus.trading.reorder.reorder_route`).

    Returns
    -------
    dict
        ``{coordinator: GroupMove}`` for those with an improving move: of
        each coordinator's :data:`GROUP_CANDIDATES` best raw moves
        (:func:`raw_group_moves`), the one of the largest gain once its new
        routes of at most :data:`GROUP_REORDER_MAX` tasks are re-ordered.
    """
    out: dict[int, GroupMove] = {}
    taken: dict[int, int] = {}
    for raw in raw_group_moves(problem, view, blocks, coord, coordinators, tol, long_chains):
        c = raw.coordinator
        if taken.get(c, 0) >= GROUP_CANDIDATES:
            continue
        taken[c] = taken.get(c, 0) + 1
        members = tuple(sorted(raw.owners))
        old = {m: view[m] for m in members}
        new = apply_group(problem, old, raw.kind, raw.tasks, raw.owners)
        score = sum(route_cost(problem, m, old[m]) for m in members)
        for m in members:
            if len(new[m]) <= GROUP_REORDER_MAX:
                new[m] = tuple(reorder_route(problem, m, list(new[m]), tol, memo))
            score -= route_cost(problem, m, new[m])
        if score > tol and (c not in out or score > out[c].gain):
            out[c] = GroupMove(
                score, raw.kind, c, members, tuple(old[m] for m in members),
                tuple(new[m] for m in members),
            )  # fmt: skip
    return out
