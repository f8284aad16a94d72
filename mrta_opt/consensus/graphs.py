"""Communication graphs: which agents hear each other in a consensus round."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Union

import numpy as np
from numpy.typing import NDArray

from mrta_opt.errors import CommunicationGraphError, InvalidGraphError, InvalidOptionError
from mrta_opt.problem import Problem, require_problem

if TYPE_CHECKING:  # networkx is imported on first use (it takes ~85 ms)
    import networkx as nx

__all__ = ["GRAPH_NAMES", "CommGraph", "GraphSpec", "check_graph_options", "communication_graph"]

GRAPH_NAMES = ("complete", "line", "ring", "star", "geometric")
GraphSpec = Union[str, "nx.Graph", NDArray[Any], None]


@dataclass(frozen=True)
class CommGraph:
    """An undirected connected communication graph over agents ``0..n-1``.

    Attributes
    ----------
    adjacency : ndarray of bool, shape (n, n)
        ``adjacency[i, k]``: ``i`` and ``k`` exchange messages (no self loops).
    neighbours : ndarray of int, shape (n, max_degree)
        Each agent's neighbours in increasing index, padded with ``-1``.
    diameter : int
        Longest shortest path (0 for one agent).
    name : str
        What it is (``"complete"``, ``"line"``, ..., ``"custom"``).
    """

    adjacency: NDArray[np.bool_]
    neighbours: NDArray[np.intp]
    diameter: int
    name: str

    @property
    def n_agents(self) -> int:
        """Number of agents."""
        return int(self.adjacency.shape[0])

    @property
    def is_complete(self) -> bool:
        """Every agent hears every other agent."""
        n = self.n_agents
        return bool(self.adjacency.sum() == n * (n - 1))

    @property
    def n_directed_edges(self) -> int:
        """Messages sent per round when every agent broadcasts to its neighbours."""
        return int(self.adjacency.sum())

    def to_networkx(self) -> nx.Graph:
        """The graph as a ``networkx.Graph``."""
        import networkx as nx

        g = nx.from_numpy_array(self.adjacency.astype(int))
        g.graph["name"] = self.name
        return g


def _from_adjacency(adj: NDArray[np.bool_], name: str) -> CommGraph:
    n = adj.shape[0]
    adj = adj.copy()
    np.fill_diagonal(adj, False)
    if not np.array_equal(adj, adj.T):
        raise InvalidGraphError("communication graph must be undirected (symmetric)")
    if adj.sum() == n * (n - 1):  # complete: no graph search needed
        nbrs = np.array([np.delete(np.arange(n), i) for i in range(n)], dtype=np.intp)
        nbrs = nbrs.reshape(n, n - 1)
        adj.setflags(write=False)
        nbrs.setflags(write=False)
        return CommGraph(adj, nbrs, min(1, n - 1), name)
    import networkx as nx

    g = nx.from_numpy_array(adj.astype(int))
    if n > 1 and not nx.is_connected(g):
        parts = sorted(sorted(c) for c in nx.connected_components(g))
        shown = "; ".join(str(p[:8]) for p in parts[:4])
        raise CommunicationGraphError(
            f"communication graph is disconnected ({len(parts)} components: {shown}); "
            "CBBA needs a connected graph to agree on one allocation"
        )
    diameter = 0 if n == 1 else int(nx.diameter(g))
    degree = adj.sum(axis=1)
    width = int(degree.max(initial=0))
    nbrs = np.full((n, width), -1, dtype=np.intp)
    for i in range(n):
        row = np.flatnonzero(adj[i])
        nbrs[i, : row.size] = row
    adj.setflags(write=False)
    nbrs.setflags(write=False)
    return CommGraph(adj, nbrs, diameter, name)


def _min_connecting_range(points: NDArray[np.float64]) -> float:
    """Longest edge of the Euclidean minimum spanning tree (Prim, O(n^2)).

    Coincident points are joined by zero-length edges (a graph library that
    reads zero weights as missing edges loses them), so coincident agents
    give range 0 instead of an error.
    """
    n = len(points)
    if n < 2:
        return 0.0
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    best = d[0].copy()
    done = np.zeros(n, dtype=bool)
    done[0] = True
    longest = 0.0
    for _ in range(n - 1):
        k = int(np.argmin(np.where(done, np.inf, best)))
        longest = max(longest, float(best[k]))
        done[k] = True
        np.minimum(best, d[k], out=best)
    return longest


def _as_adjacency(spec: Any, n: int) -> NDArray[np.bool_]:
    try:
        adj = np.asarray(spec)
    except ValueError:  # ragged rows
        raise InvalidGraphError(
            f"graph: adjacency matrix must be rectangular ({n}, {n}); its rows differ in length"
        ) from None
    if adj.shape != (n, n):
        raise InvalidGraphError(
            f"graph: adjacency matrix must have shape ({n}, {n}), got {adj.shape}"
        )
    if adj.dtype.kind == "b":
        return adj
    if adj.dtype.kind not in "iuf":
        raise InvalidGraphError(
            f"graph: adjacency matrix must hold booleans or 0/1 numbers, got {adj.dtype} values"
        )
    ok = np.isin(adj, (0, 1))
    if not ok.all():
        i, k = np.argwhere(~ok)[0].tolist()
        raise InvalidGraphError(
            "graph: adjacency matrix must hold booleans or 0/1 numbers; "
            f"entry ({i}, {k}) is {adj[i, k]!r}"
        )
    return adj.astype(bool)


def check_graph_options(spec: Any, comm_range: Any = None) -> None:
    """Check a ``graph`` option and its ``comm_range`` before any world is seen.

    Parameters
    ----------
    spec : str, networkx.Graph, array or None
        The ``graph`` option (see :func:`communication_graph`).
    comm_range : float, optional
        The ``comm_range`` option; only ``"geometric"`` reads it.

    Raises
    ------
    InvalidGraphError
        For an empty or unknown graph name, or a ``comm_range`` given with a
        graph that has no range (every graph but ``"geometric"``).
    """
    if isinstance(spec, str) and spec not in GRAPH_NAMES:
        what = "an empty name" if spec == "" else f"unknown graph {spec!r}"
        raise InvalidGraphError(
            f"graph: {what}; use one of {', '.join(GRAPH_NAMES)}, "
            "a networkx.Graph or an adjacency matrix"
        )
    if comm_range is not None and not (isinstance(spec, str) and spec == "geometric"):
        shown = "'complete' (the default)" if spec is None else _describe(spec)
        raise InvalidGraphError(
            f"comm_range={comm_range!r} is given with graph {shown}, which does not read it; "
            "only graph='geometric' has a range (drop comm_range or use that graph)"
        )


def _describe(spec: Any) -> str:
    if isinstance(spec, str):
        return repr(spec)
    return f"of type {type(spec).__name__}"


def _edge_weights_positive(g: nx.Graph) -> None:
    """Refuse edges whose ``weight`` is not a number > 0 (they would vanish as non-links)."""
    for u, v, w in g.edges(data="weight", default=1):
        ok = not isinstance(w, (bool, np.bool_)) and isinstance(
            w, (int, float, np.integer, np.floating)
        )
        if not (ok and np.isfinite(w) and w > 0):
            raise InvalidGraphError(
                f"graph: edge ({u}, {v}) has weight {w!r}; every edge of a communication "
                "graph is a link, so its weight must be a finite number > 0 (or absent)"
            )


def communication_graph(
    spec: GraphSpec, problem: Problem, *, comm_range: float | None = None
) -> CommGraph:
    """Build the communication graph for ``problem``'s agents.

    Parameters
    ----------
    spec : str, networkx.Graph, array or None
        ``"complete"`` (default, also ``None``), ``"line"`` (agents in index
        order), ``"ring"``, ``"star"`` (agent 0 at the hub), ``"geometric"``
        (agents whose starts are within ``comm_range``), a ``networkx.Graph``
        on nodes ``0..n_agents-1`` (an edge's ``weight``, if set, must be a
        number > 0), or a boolean adjacency matrix.
    problem : Problem
        Supplies the number of agents and their starts.
    comm_range : float, optional
        Radius of ``"geometric"``; default the smallest radius that connects
        the agents (the longest edge of their Euclidean minimum spanning tree).
        Refused with any other graph, which would ignore it.

    Raises
    ------
    CommunicationGraphError
        For a disconnected graph; its subclass ``InvalidGraphError`` (also an
        ``InvalidOptionError``) for wrong nodes, shape or entries (an
        adjacency matrix holds booleans or 0/1 numbers), an edge weight that
        is not > 0, an empty or unknown name, or ``comm_range`` with a graph
        other than ``"geometric"``.
    InvalidOptionError
        For a ``comm_range`` that is not a finite number >= 0.
    """
    import networkx as nx

    require_problem("communication_graph", problem)
    check_graph_options(spec, comm_range)
    n = problem.n_agents
    if spec is None or isinstance(spec, str):
        name = spec or "complete"
        if name == "complete":
            adj = ~np.eye(n, dtype=bool)
        elif name in ("line", "ring", "star"):
            g = {"line": nx.path_graph, "ring": nx.cycle_graph, "star": nx.star_graph}[name]
            adj = nx.to_numpy_array(g(n - 1 if name == "star" else n), nodelist=range(n)) > 0
        else:  # geometric (check_graph_options refused every other name)
            pts = problem.agents
            r = _min_connecting_range(pts) if comm_range is None else _as_range(comm_range)
            d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
            adj = d <= r * (1 + 1e-12)
        return _from_adjacency(np.asarray(adj, dtype=bool), name)
    if isinstance(spec, nx.Graph):
        if set(spec.nodes) != set(range(n)):
            raise InvalidGraphError(
                f"graph nodes must be the agents 0..{n - 1}; got {len(spec)} nodes"
            )
        if spec.is_directed():
            raise InvalidGraphError("communication graph must be undirected")
        _edge_weights_positive(spec)
        adj = nx.to_numpy_array(spec, nodelist=range(n), weight=None) > 0
        return _from_adjacency(adj, str(spec.graph.get("name") or "custom"))
    return _from_adjacency(_as_adjacency(spec, n), "custom")


def _as_range(comm_range: Any) -> float:
    if (
        isinstance(comm_range, (bool, np.bool_))
        or not isinstance(comm_range, (int, float, np.integer, np.floating))
        or not (np.isfinite(comm_range) and comm_range >= 0)
    ):
        raise InvalidOptionError(
            f"comm_range must be None (the smallest connecting radius) or a finite "
            f"number >= 0, got {comm_range!r}"
        )
    return float(comm_range)
