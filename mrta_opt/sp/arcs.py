"""Reduced arc costs under the master's duals, and the ng-route memory.

A route's reduced cost is the sum of its arcs' (:class:`ArcCosts`): the
distance minus the dual of the task entered, minus the duals of the
capacity cuts entered, and for an agent's first arc minus the agent's dual;
subset-row cuts add a penalty per triple met twice. :class:`NgMemory` holds
each task's :data:`NG_SIZE` nearest tasks and the memory a path keeps when a
task is put in front of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["NG_SIZE", "ArcCosts", "NgMemory", "arc_costs"]

#: tasks each task remembers in the ng-route relaxation
NG_SIZE = 8


@dataclass(frozen=True)
class ArcCosts:
    """Reduced costs of every arc under one set of duals.

    Attributes
    ----------
    start : ndarray, shape (n_agents, n_tasks)
        Agent ``a`` to task ``j``: ``d(a, j) - pi_j - mu_a - sum of the duals
        of the cuts whose set holds j``.
    task : ndarray, shape (n_tasks, n_tasks)
        Task ``i`` to task ``j``: ``d(i, j) - pi_j - sum of the duals of the
        cuts whose set holds j but not i``; ``inf`` on the diagonal.
    sr_bits : ndarray of uint64, shape (n_tasks,), optional
        Bit ``s`` set when subset-row cut ``s`` holds the task.
    sr_table : ndarray, shape (n_bytes, 256), optional
        ``sr_table[b, v]``: the penalty of the cuts of byte ``b`` of a bit
        word whose byte is ``v`` (minus their duals, so ``>= 0``).
    """

    start: NDArray[np.float64]
    task: NDArray[np.float64]
    sr_bits: NDArray[np.uint64] | None = None
    sr_table: NDArray[np.float64] | None = None

    def penalty(self, bits: NDArray[np.uint64]) -> NDArray[np.float64]:
        """Summed penalty of the subset-row cuts whose bit is set in ``bits``."""
        out = np.zeros(bits.shape)
        if self.sr_table is None:
            return out
        for b in range(self.sr_table.shape[0]):
            out += self.sr_table[b, ((bits >> np.uint64(8 * b)) & np.uint64(255)).astype(np.intp)]
        return out


def arc_costs(
    start_dist: NDArray[np.float64],
    task_dist: NDArray[np.float64],
    task_duals: NDArray[np.float64],
    agent_duals: NDArray[np.float64],
    cut_sets: NDArray[np.bool_] | None = None,
    cut_duals: NDArray[np.float64] | None = None,
    sr_sets: NDArray[np.bool_] | None = None,
    sr_duals: NDArray[np.float64] | None = None,
) -> ArcCosts:
    """Fold the master's duals into the arc costs.

    Parameters
    ----------
    start_dist, task_dist : ndarray
        Distances agent -> task ``(n_a, n_t)`` and task -> task ``(n_t, n_t)``.
    task_duals : ndarray, shape (n_t,)
        Duals of the cover rows (free sign).
    agent_duals : ndarray, shape (n_a,)
        Duals of the ``<= 1`` agent rows (``<= 0``).
    cut_sets : ndarray of bool, shape (n_cuts, n_t), optional
        Membership of each capacity cut's set.
    cut_duals : ndarray, shape (n_cuts,), optional
        Duals of the ``inflow(S) >= k(S)`` rows (``>= 0``).
    sr_sets : ndarray of bool, shape (n_sr, n_t), optional
        Task triples of the subset-row cuts (at most 64).
    sr_duals : ndarray, shape (n_sr,), optional
        Duals of their ``<= 1`` rows (``<= 0``): a route pays ``-dual`` each
        time it reaches a second task of the triple.

    Returns
    -------
    ArcCosts
    """
    n_t = task_dist.shape[0]
    enter = np.asarray(task_duals, dtype=np.float64).copy()
    inner = np.zeros((n_t, n_t))
    if cut_sets is not None and cut_duals is not None and len(cut_duals):
        member = cut_sets.astype(np.float64)
        enter += cut_duals @ member
        inner = (member.T * cut_duals) @ member  # sum of duals of cuts holding both i and j
    start = start_dist - enter[None, :] - np.asarray(agent_duals, dtype=np.float64)[:, None]
    task = task_dist - enter[None, :] + inner
    np.fill_diagonal(task, np.inf)
    if sr_sets is None or sr_duals is None or not len(sr_duals):
        return ArcCosts(start=start, task=task)
    n_sr = len(sr_duals)
    if n_sr > 64:
        raise ValueError(f"at most 64 subset-row cuts, got {n_sr}")
    weights = np.maximum(-np.asarray(sr_duals, dtype=np.float64), 0.0)
    one = np.uint64(1)
    bits = np.zeros(n_t, dtype=np.uint64)
    for c in range(n_sr):
        bits[sr_sets[c]] |= one << np.uint64(c)
    n_bytes = (n_sr + 7) // 8
    table = np.zeros((n_bytes, 256))
    for b in range(n_bytes):
        for bit in range(8):
            c = 8 * b + bit
            if c < n_sr:
                table[b, (np.arange(256) >> bit) & 1 == 1] += weights[c]
    return ArcCosts(start=start, task=task, sr_bits=bits, sr_table=table)


@dataclass(frozen=True)
class NgMemory:
    """ng-neighbourhoods and the memory a path keeps when a task is put in front.

    Attributes
    ----------
    neighbours : ndarray, shape (n_t, K)
        The ``K`` nearest other tasks of each task (ties by index).
    position : ndarray of int8, shape (n_t, n_t)
        ``position[i, j]``: where ``j`` sits in ``neighbours[i]``, or -1.
    successor : ndarray of uint8, shape (n_t, n_t, 2**K)
        ``successor[i, j, m]``: the memory (bits over ``neighbours[j]``) of the
        path ``j, i, ...`` when the path from ``i`` remembers ``m`` (bits
        over ``neighbours[i]``; ``i`` itself is always remembered).
    """

    neighbours: NDArray[np.intp]
    position: NDArray[np.int8]
    successor: NDArray[np.uint8]

    @classmethod
    def build(cls, task_dist: NDArray[np.float64], size: int = NG_SIZE) -> NgMemory:
        """The memory structure of the ``size`` nearest tasks (at most 8)."""
        n_t = task_dist.shape[0]
        k = max(0, min(size, n_t - 1, 8))
        d = np.array(task_dist, dtype=np.float64)
        np.fill_diagonal(d, np.inf)
        neighbours = np.argsort(d, axis=1, kind="stable")[:, :k].astype(np.intp)
        position = np.full((n_t, n_t), -1, dtype=np.int8)
        rows = np.repeat(np.arange(n_t), k)
        position[rows, neighbours.ravel()] = np.tile(np.arange(k, dtype=np.int8), n_t)
        # bit that task t gets in j's memory, for t = i and t = neighbours[i, b]
        base = np.where(position.T >= 0, np.left_shift(1, position.T.astype(np.int64)), 0)
        contrib = np.zeros((n_t, n_t, k), dtype=np.int64)
        for b in range(k):
            pos = position[:, neighbours[:, b]].T  # pos[i, j] = position[j, neighbours[i, b]]
            contrib[:, :, b] = np.where(pos >= 0, np.left_shift(1, pos.astype(np.int64)), 0)
        successor = np.zeros((n_t, n_t, 1 << k), dtype=np.uint8)
        successor[:, :, 0] = base
        for m in range(1, 1 << k):
            low = m & -m
            successor[:, :, m] = successor[:, :, m ^ low] | contrib[:, :, low.bit_length() - 1]
        return cls(neighbours, position, successor)
