"""The CBBA consensus table (Choi, Brunet, How 2009, Table 1), vectorised.

Receiver ``i`` compares, per task, what sender ``k`` believes (``z_kj``,
``y_kj``) with its own belief (``z_ij``, ``y_ij``). ``m`` and ``n`` are third
agents. Each element gets one of three actions: leave, update
(``y_ij, z_ij <- y_kj, z_kj``) or reset (``y_ij <- 0, z_ij <- none``).

==  ==========  ============  ===============================================
#   sender      receiver      action
==  ==========  ============  ===============================================
1   k           i             update if y_kj > y_ij
2   k           k             update
3   k           m             update if s_km > s_im or y_kj > y_ij
4   k           none          update
5   i           i             leave
6   i           k             reset
7   i           m             reset if s_km > s_im
8   i           none          leave
9   m           i             update if s_km > s_im and y_kj > y_ij
10  m           k             update if s_km > s_im, else reset
11  m           m             update if s_km > s_im
12  m           n             update if s_km > s_im and s_kn > s_in;
                              update if s_km > s_im and y_kj > y_ij;
                              reset if s_kn > s_in and s_im > s_km
13  m           none          update if s_km > s_im
14  none        i             leave
15  none        k             update
16  none        m             update if s_km > s_im
17  none        none          leave
==  ==========  ============  ===============================================

``y_kj > y_ij`` is :func:`outbids`: higher by more than ``eps``, or within
``eps`` and held by the lower agent index.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mrta_opt.consensus.state import NO_AGENT

__all__ = ["LEAVE", "RESET", "UPDATE", "outbids", "table_action", "table_case"]

LEAVE, UPDATE, RESET = 0, 1, 2
DEFAULT_EPS = 1e-9


def outbids(
    y_a: NDArray[np.float64],
    who_a: NDArray[np.intp],
    y_b: NDArray[np.float64],
    who_b: NDArray[np.intp],
    eps: float = DEFAULT_EPS,
) -> NDArray[np.bool_]:
    """Does bid ``y_a`` held by ``who_a`` beat ``y_b`` held by ``who_b``?

    Higher by more than ``eps`` wins; within ``eps`` the lower agent index
    wins. Against no holder (``who_b = -1``, ``y_b = 0``) a bid must exceed
    ``eps``. Equal infinite bids tie too: the bids are compared through
    ``y + eps``, never subtracted, so ``inf`` against ``inf`` is a tie
    without an ``inf - inf``.
    """
    out = y_a > y_b + eps
    tie = (y_a + eps >= y_b) & ~out
    if tie.any():
        out |= tie & (who_a < who_b) & (who_a >= 0) & (who_b >= 0)
    return out


def table_case(
    i: NDArray[np.intp], k: NDArray[np.intp], z_i: NDArray[np.intp], z_k: NDArray[np.intp]
) -> NDArray[np.int8]:
    """Which of the 17 rows applies (1-17), elementwise."""
    s_none, r_none = z_k == NO_AGENT, z_i == NO_AGENT
    s_k, s_i = z_k == k, z_k == i
    s_m = ~(s_none | s_k | s_i)
    r_i, r_k = z_i == i, z_i == k
    r_m = ~(r_none | r_i | r_k)
    same = z_i == z_k
    conds = [
        s_k & r_i, s_k & r_k, s_k & r_m, s_k & r_none,
        s_i & r_i, s_i & r_k, s_i & r_m, s_i & r_none,
        s_m & r_i, s_m & r_k, s_m & r_m & same, s_m & r_m & ~same, s_m & r_none,
        s_none & r_i, s_none & r_k, s_none & r_m, s_none & r_none,
    ]  # fmt: skip
    return np.select(conds, list(range(1, 18)), 0).astype(np.int8)


def table_action(
    i: NDArray[np.intp],
    k: NDArray[np.intp],
    y_i: NDArray[np.float64],
    z_i: NDArray[np.intp],
    y_k: NDArray[np.float64],
    z_k: NDArray[np.intp],
    s_k_zk: NDArray[np.float64],
    s_i_zk: NDArray[np.float64],
    s_k_zi: NDArray[np.float64],
    s_i_zi: NDArray[np.float64],
    eps: float = DEFAULT_EPS,
) -> NDArray[np.int8]:
    """Receiver ``i``'s action on each element of a message from ``k``.

    Parameters
    ----------
    i, k : ndarray of int
        Receiver and sender per element (broadcastable).
    y_i, z_i, y_k, z_k : ndarray
        Receiver's and sender's winning bid and winner per element.
    s_k_zk, s_i_zk : ndarray
        Sender's and receiver's timestamps about the sender's winner ``z_kj``
        (``s_km``, ``s_im`` when ``z_kj = m``); ignored where it is no agent.
    s_k_zi, s_i_zi : ndarray
        The same about the receiver's winner ``z_ij`` (``s_kn``, ``s_in``).
    eps : float
        Tie tolerance of :func:`outbids`.

    Returns
    -------
    ndarray of int8
        ``LEAVE`` (0), ``UPDATE`` (1) or ``RESET`` (2).
    """
    case = table_case(i, k, z_i, z_k)
    beats = outbids(y_k, z_k, y_i, z_i, eps)
    newer_k = s_k_zk > s_i_zk  # sender fresher about its winner m
    newer_i = s_k_zi > s_i_zi  # sender fresher about the receiver's winner
    older_k = s_i_zk > s_k_zk
    upd = (
        (case == 1) & beats
        | (case == 2)
        | (case == 3) & (newer_i | beats)
        | (case == 4)
        | (case == 9) & newer_k & beats
        | (case == 10) & newer_k
        | (case == 11) & newer_k
        | (case == 12) & newer_k & (newer_i | beats)
        | (case == 13) & newer_k
        | (case == 15)
        | (case == 16) & newer_i
    )
    rst = (
        (case == 6)
        | (case == 7) & newer_i
        | (case == 10) & ~newer_k
        | (case == 12) & ~upd & newer_i & older_k
    )
    return np.where(upd, UPDATE, np.where(rst, RESET, LEAVE)).astype(np.int8)
