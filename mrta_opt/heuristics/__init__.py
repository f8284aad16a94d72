"""Centralised construction and improvement heuristics on the shared insertion kernel.

- :func:`sequential_greedy` (:mod:`.insertion`): cheapest-insertion construction
  under any score; the ``greedy`` method and the MILP's first incumbent.
- :func:`improve_routes` (:mod:`.local_search`): relocate, swap, 2-opt* and
  2-opt until no move helps.
"""

from mrta_opt.heuristics.insertion import ScoreFunction, sequential_greedy
from mrta_opt.heuristics.local_search import improve_routes

__all__ = ["ScoreFunction", "improve_routes", "sequential_greedy"]
