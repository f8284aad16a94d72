"""Communication-graph options: an empty name, a range the graph ignores, edge weights."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from mrta_opt import save, solve, worlds
from mrta_opt.cli import main
from mrta_opt.consensus.graphs import communication_graph
from mrta_opt.errors import InvalidGraphError


def test_graph_edge_weights_that_are_not_positive_are_named():
    p = worlds.random_problem(3, 4, seed=0)
    for w in (0, -1.0, float("nan")):
        g = nx.path_graph(3)
        g[0][1]["weight"] = w
        with pytest.raises(InvalidGraphError, match=r"edge \(0, 1\) has weight") as err:
            communication_graph(g, p)
        assert "disconnected" not in str(err.value)
    g = nx.path_graph(3)
    nx.set_edge_attributes(g, 2.5, "weight")  # positive weights: the links are the edges
    assert communication_graph(g, p).diameter == 2


def test_empty_graph_name_and_an_ignored_comm_range_are_refused():
    p = worlds.random_problem(3, 4, seed=0)
    with pytest.raises(InvalidGraphError, match="graph: an empty name"):
        communication_graph("", p)
    with pytest.raises(InvalidGraphError, match="graph: an empty name"):
        solve(p, "cbba", graph="")
    for graph in (None, "complete", "ring", nx.path_graph(3), np.ones((3, 3), bool)):
        with pytest.raises(InvalidGraphError, match="does not read it"):
            communication_graph(graph, p, comm_range=5.0)
    assert communication_graph("geometric", p, comm_range=1e3).is_complete


def test_solve_cli_refuses_an_empty_graph(tmp_path, capsys):
    world = tmp_path / "w.json"
    save(worlds.random_problem(2, 3, seed=1), world)
    assert main(["solve", str(world), "--method", "cbba", "-O", "graph="]) == 2
    assert "graph: an empty name" in capsys.readouterr().err
