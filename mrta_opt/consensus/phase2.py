"""Phase 2, consensus: message exchange with the table, timestamps, release.

Each receiver applies the table to its delivered neighbours' messages one
sender at a time, in increasing sender index, starting from its own belief;
all messages are the senders' states at the end of Phase 1. Timestamps are
updated after conflict resolution. The general exchange is vectorised over
(receiver, task) pairs, restricted to pairs where some delivered message
differs from the receiver's belief (all other pairs cannot change).

On a complete graph without message loss every timestamp comparison is a
tie (everyone heard everyone last round), the table reduces to rows 1-4
(a sender's claims on its own behalf) and the resets of rows 6, 10 and 15,
and the sequential result has a closed form computed in ``O(n_agents *
n_tasks)``: :func:`exchange_complete`. It equals :func:`exchange` except
where three or more bids lie within ``eps`` of each other (then the
closed form gives the task to the lowest agent within ``eps`` of the top).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mrta_opt.consensus.state import NO_AGENT, AgentState
from mrta_opt.consensus.table import RESET, UPDATE, table_action
from mrta_opt.problem import Problem

__all__ = ["exchange", "exchange_complete", "release_outbid", "update_timestamps"]


def update_timestamps(
    s: NDArray[np.float64], delivered: NDArray[np.bool_], now: float
) -> NDArray[np.float64]:
    """``s_ik <- now`` for delivered neighbours ``k``; otherwise the freshest of
    own and delivered neighbours' timestamps about ``k``; ``s_ii <- now``."""
    heard = np.where(delivered[:, :, None], s[None, :, :], -np.inf).max(axis=1)
    out = np.maximum(s, heard)
    out[delivered] = now
    np.fill_diagonal(out, now)
    return out


def exchange(
    state: AgentState,
    neighbours: NDArray[np.intp],
    delivered: NDArray[np.bool_],
    now: float,
    eps: float,
) -> None:
    """Apply the consensus table to every delivered message (in place).

    Parameters
    ----------
    neighbours : ndarray of int, shape (n_agents, max_degree)
        Each receiver's neighbours in processing order, padded with ``-1``.
    delivered : ndarray of bool, shape (n_agents, n_agents)
        ``delivered[i, k]``: ``i`` receives ``k``'s message this round.
    now : float
        This round's time (for the timestamps).
    """
    y0, z0, s0 = state.y.copy(), state.z.copy(), state.s
    n_a, n_t = y0.shape
    if n_t and n_a > 1:
        agree = (y0 == y0[0]).all(axis=0) & (z0 == z0[0]).all(axis=0)
        cols = np.flatnonzero(~agree)
        if cols.size:
            ys, zs = y0[:, cols], z0[:, cols]
            differ = (ys[None, :, :] != ys[:, None, :]) | (zs[None, :, :] != zs[:, None, :])
            contested = (differ & delivered[:, :, None]).any(axis=1)
            pi, pc = np.nonzero(contested)
            pj = cols[pc]
            cy, cz = y0[pi, pj], z0[pi, pj]
            for slot in range(neighbours.shape[1]):
                k = neighbours[pi, slot]
                ok = k >= 0
                ok[ok] = delivered[pi[ok], k[ok]]
                sel = np.flatnonzero(ok)
                if sel.size == 0:
                    continue
                ii, kk, jj = pi[sel], k[sel], pj[sel]
                yk, zk = y0[kk, jj], z0[kk, jj]
                yi, zi = cy[sel], cz[sel]
                a, b = np.maximum(zk, 0), np.maximum(zi, 0)
                act = table_action(
                    ii, kk, yi, zi, yk, zk, s0[kk, a], s0[ii, a], s0[kk, b], s0[ii, b], eps
                )
                upd, rst = act == UPDATE, act == RESET
                cy[sel] = np.where(upd, yk, np.where(rst, 0.0, yi))
                cz[sel] = np.where(upd, zk, np.where(rst, NO_AGENT, zi))
            state.y[pi, pj] = cy
            state.z[pi, pj] = cz
    state.s = update_timestamps(s0, delivered, now)


def exchange_complete(state: AgentState, now: float, eps: float) -> None:
    """:func:`exchange` on a complete graph with every message delivered (in place)."""
    y0, z0 = state.y, state.z
    n_a, n_t = y0.shape
    if n_t and n_a > 1:
        ids = np.arange(n_a)
        claims = z0 == ids[:, None]
        yc = np.where(claims, y0, -np.inf)
        top = yc.max(axis=0)
        has = top > -np.inf  # a +inf claim is a claim
        win = np.argmax(claims & (y0 >= top - eps), axis=0)
        col = np.arange(n_t)
        new_y = np.broadcast_to(np.where(has, y0[win, col], 0.0), (n_a, n_t)).copy()
        new_z = np.broadcast_to(np.where(has, win, NO_AGENT), (n_a, n_t)).copy()
        # Receivers believing in a third agent m: claims before m only count
        # if one beats that belief; otherwise m's own message decides first.
        si, sj = np.nonzero((z0 >= 0) & (z0 != ids[:, None]))
        if si.size:
            m, y_old = z0[si, sj], y0[si, sj]
            before = np.full((n_a, n_t), -np.inf)
            before[1:] = np.maximum.accumulate(yc, axis=0)[:-1]
            late = before[m, sj] < y_old - eps
            if late.any():
                si, sj, m = si[late], sj[late], m[late]
                # The outcome depends on (m, j) only: solve each distinct pair once.
                need = np.zeros((n_a, n_t), dtype=bool)
                need[m, sj] = True
                um, uj = np.nonzero(need)
                after = np.maximum.accumulate(yc[::-1], axis=0)[::-1]
                top2 = after[um, uj]
                ok = (ids[None, :] >= um[:, None]) & claims[:, uj].T
                ok &= y0[:, uj].T >= top2[:, None] - eps
                w2 = np.argmax(ok, axis=1)
                has2 = top2 > -np.inf
                y2 = np.zeros((n_a, n_t))
                z2 = np.zeros((n_a, n_t), dtype=z0.dtype)
                y2[um, uj] = np.where(has2, y0[w2, uj], 0.0)
                z2[um, uj] = np.where(has2, w2, NO_AGENT)
                new_y[si, sj] = y2[m, sj]
                new_z[si, sj] = z2[m, sj]
        state.y, state.z = new_y, new_z
    state.s = np.full_like(state.s, now)


def release_outbid(problem: Problem, state: AgentState, reset: str = "own") -> NDArray[np.intp]:
    """Release every bundle task after the first one the agent no longer wins.

    The first outbid task keeps the new winner's information; all of them
    leave the bundle and the path. Later bundle tasks are reset
    (``y <- 0``, ``z <- none``) in the agent's own view: with ``reset="own"``
    (default) only those it still believes it wins, as in the reference
    MATLAB CBBA (a winner learned in this round's exchange is kept); with
    ``reset="all"`` every one, as the paper's equations read. The latter
    forgets winners it has just learned and re-bids on them next round, so
    it needs about one round per task to settle. Returns how many tasks each
    agent dropped.
    """
    n = state.length
    width = int(n.max(initial=0))
    if width == 0:
        return np.zeros_like(n)
    ids = np.arange(n.size)
    cols = np.arange(width)[None, :]
    bun = state.bundle[:, :width]
    valid = cols < n[:, None]
    lost = valid & (state.z[ids[:, None], np.maximum(bun, 0)] != ids[:, None])
    has_lost = lost.any(axis=1)
    nbar = np.where(has_lost, np.argmax(lost, axis=1), n)
    after = valid & (cols > nbar[:, None])
    if reset == "own":
        after &= ~lost
    elif reset != "all":
        raise ValueError(f"reset must be 'own' or 'all', got {reset!r}")
    ri, ci = np.nonzero(after)
    state.y[ri, bun[ri, ci]] = 0.0
    state.z[ri, bun[ri, ci]] = NO_AGENT
    dropped = n - nbar
    rows = np.flatnonzero(has_lost)
    state.truncate(problem, rows, nbar[rows])
    return dropped
