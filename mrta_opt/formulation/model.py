"""The solver-neutral MILP: sparse rows, bounds, integrality and index maps."""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mrta_opt.problem import Problem

__all__ = ["INF", "MilpModel", "VarGroup"]

INF = float("inf")


@dataclass(frozen=True)
class VarGroup:
    """A block of columns with a common meaning.

    Attributes
    ----------
    name : str
        ``"x"`` (agent starts at task), ``"y"`` (task follows task),
        ``"f"``/``"g"`` (flows), ``"u"`` (MTZ loads).
    start : int
        First column of the block.
    keys : ndarray of int, shape (size, k)
        The index tuple of each column, e.g. ``(a, j)`` for ``x``.
    """

    name: str
    start: int
    keys: NDArray[np.intp]

    @property
    def size(self) -> int:
        """Number of columns in the block."""
        return int(self.keys.shape[0])

    @property
    def columns(self) -> range:
        """The column indices of the block."""
        return range(self.start, self.start + self.size)


@dataclass
class MilpModel:
    """``min c x  s.t.  row_lo <= A x <= row_hi,  col_lo <= x <= col_hi``.

    Built once by :func:`mrta_opt.formulation.build_model`; backends translate
    it. Cuts are appended with :meth:`add_rows` (the base rows are never
    changed), so a backend session can forward only the new rows.

    Attributes
    ----------
    problem : Problem
        The instance the model encodes.
    formulation : str
        ``"dfj"``, ``"flow"`` or ``"mtz"``.
    c, col_lo, col_hi : ndarray, shape (n_cols,)
        Costs and column bounds.
    integer : ndarray of bool, shape (n_cols,)
        Which columns are integer (all of them binary here).
    A : scipy.sparse.csr_matrix, shape (n_rows, n_cols)
        Constraint matrix (base rows then cuts).
    row_lo, row_hi : ndarray, shape (n_rows,)
        Row bounds (``-inf``/``inf`` where open).
    groups : dict of str to VarGroup
        Column blocks by name.
    x_col : ndarray of int, shape (n_agents, n_tasks)
        Column of ``x[a, j]``.
    y_col : ndarray of int, shape (n_tasks, n_tasks)
        Column of ``y[i, j]``; ``-1`` where there is none (``i == j``, or capacity 1).
    n_base_rows : int
        Rows of the formulation itself; later rows are cuts.
    row_blocks : list of (str, int)
        Row blocks in order, ``(name, count)``: ``indeg``, ``outdeg``, ..., then ``cut``.
    scale : float
        The length of one cost unit: ``c @ x * scale`` is the total distance.
        1 for a model built from a problem (costs are distances); exported
        models are written in mission units
        (:func:`mrta_opt.formulation.scale.milp_unit`).
    """

    problem: Problem
    formulation: str
    c: NDArray[np.float64]
    col_lo: NDArray[np.float64]
    col_hi: NDArray[np.float64]
    integer: NDArray[np.bool_]
    A: sp.csr_matrix
    row_lo: NDArray[np.float64]
    row_hi: NDArray[np.float64]
    groups: dict[str, VarGroup]
    x_col: NDArray[np.intp]
    y_col: NDArray[np.intp]
    n_base_rows: int
    row_blocks: list[tuple[str, int]] = field(default_factory=list)
    scale: float = 1.0

    @property
    def n_cols(self) -> int:
        """Number of columns."""
        return int(self.c.shape[0])

    @property
    def n_rows(self) -> int:
        """Number of rows, cuts included."""
        return int(self.A.shape[0])

    @property
    def n_cuts(self) -> int:
        """Rows added after the base formulation."""
        return self.n_rows - self.n_base_rows

    @property
    def nnz(self) -> int:
        """Nonzeros of ``A``."""
        return int(self.A.nnz)

    def add_rows(
        self, rows: sp.csr_matrix, lo: NDArray[np.float64], hi: NDArray[np.float64]
    ) -> None:
        """Append rows (cuts) ``lo <= rows @ x <= hi``."""
        rows = sp.csr_matrix(rows)
        if rows.shape[1] != self.n_cols:
            raise ValueError(f"cut rows have {rows.shape[1]} columns, model has {self.n_cols}")
        self.A = sp.vstack([self.A, rows], format="csr")
        self.row_lo = np.concatenate([self.row_lo, np.asarray(lo, dtype=np.float64)])
        self.row_hi = np.concatenate([self.row_hi, np.asarray(hi, dtype=np.float64)])
        self.row_blocks.append(("cut", rows.shape[0]))

    def objective(self, values: NDArray[np.float64]) -> float:
        """``c @ values``."""
        return float(self.c @ values)

    def row_names(self) -> list[str]:
        """Readable names, ``indeg[j]``, ..., ``cut[k]``, one per row."""
        names: list[str] = []
        count: dict[str, int] = {}
        for name, n in self.row_blocks:
            k0 = count.get(name, 0)
            names.extend(f"{name}[{k}]" for k in range(k0, k0 + n))
            count[name] = k0 + n
        return names

    def column_names(self) -> list[str]:
        """Readable names, ``x[a,j]``, ``y[i,j]``, ... one per column."""
        names = [""] * self.n_cols
        for g in self.groups.values():
            for k, key in enumerate(g.keys):
                names[g.start + k] = f"{g.name}[{','.join(str(int(v)) for v in key)}]"
        return names

    def copy(self) -> MilpModel:
        """An independent copy (cuts added to it leave this model alone)."""
        return MilpModel(
            problem=self.problem,
            formulation=self.formulation,
            c=self.c.copy(),
            col_lo=self.col_lo.copy(),
            col_hi=self.col_hi.copy(),
            integer=self.integer.copy(),
            A=self.A.copy(),
            row_lo=self.row_lo.copy(),
            row_hi=self.row_hi.copy(),
            groups=dict(self.groups),
            x_col=self.x_col,
            y_col=self.y_col,
            n_base_rows=self.n_base_rows,
            row_blocks=list(self.row_blocks),
            scale=self.scale,
        )

    def values_from_routes(self, routes: tuple[tuple[int, ...], ...]) -> NDArray[np.float64]:
        """A full column vector encoding ``routes`` (for warm starts).

        Auxiliary columns (flows, loads) get the values the routes imply.

        Raises
        ------
        ValueError
            If the routes use an arc the model does not have (pruned).
        """
        v = np.zeros(self.n_cols)
        pos = np.zeros(self.problem.n_tasks)
        remaining = np.zeros(self.problem.n_tasks)
        for a, route in enumerate(routes):
            if not route:
                continue
            cols = [self.x_col[a, route[0]]] + [self.y_col[i, j] for i, j in pairwise(route)]
            if min(cols) < 0:
                raise ValueError(f"route of agent {a} uses an arc this model does not have")
            v[cols] = 1.0
            for q, t in enumerate(route):
                pos[t] = q + 1
                remaining[t] = len(route) - q
        if "u" in self.groups:
            g = self.groups["u"]
            v[g.start : g.start + g.size] = pos[g.keys[:, 0]]
        for name, base in (("xq", "x"), ("yq", "y")):
            if name in self.groups:
                g, b = self.groups[name], self.groups[base]
                # xq/yq keys: (a or i, j, q); on when the arc is used and q = tasks left from j
                used = v[b.start : b.start + b.size]
                arc = np.repeat(np.arange(b.size), g.size // max(b.size, 1))
                hit = used[arc] * (remaining[g.keys[:, 1]] == g.keys[:, 2])
                v[g.start : g.start + g.size] = hit
        for name, base in (("g", "x"), ("f", "y")):
            if name in self.groups:
                g, b = self.groups[name], self.groups[base]
                flows = remaining[g.keys[:, 1]] * v[b.start : b.start + b.size]
                v[g.start : g.start + g.size] = flows
        return v
