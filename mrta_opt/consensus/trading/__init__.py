"""Phase 3: decentralised improvement after consensus (``improve="route" | "trade" | "search"``).

Consensus (Phases 1 and 2) ends on a greedy-like allocation. Phase 3 starts
from the agreed allocation (after convergence, or the valid allocation of a
capped run, :func:`~mrta_opt.consensus.allocation.final_routes`) and improves
it round by round. Every round ends in a valid allocation and the total
distance never increases.

``route``: each agent re-orders its own route, with no messages, in one round:
exactly by a Held-Karp dynamic program up to :data:`HELD_KARP_MAX` tasks,
by 2-opt and or-opt moves (segments of 1-3 tasks) on longer routes.

``trade``: ``route``, then exchanges between neighbours of the communication
graph until no neighbour pair has an improving move.

One layer per module, each importing only those above it:

- :mod:`~mrta_opt.consensus.trading.reorder`: re-ordering one route
  (:func:`held_karp`, 2-opt/or-opt local search, :func:`reorder_route`);
- :mod:`~mrta_opt.consensus.trading.moves`: the pair move set
  (:class:`MoveKind`, :class:`Move`, :func:`best_pair_moves`,
  :func:`candidate_moves`, :func:`apply_move`);
- :mod:`~mrta_opt.consensus.trading.scoring`: a pair's candidate moves
  scored on re-ordered routes (the ``REORDER_*`` parameters);
- :mod:`~mrta_opt.consensus.trading.chains`: cycles and chains among three
  agents (:class:`GroupMove`, :func:`group_moves`);
- :mod:`~mrta_opt.consensus.trading.search`: ruin-and-recreate on a
  neighbourhood (:func:`neighbourhood_search`);
- :mod:`~mrta_opt.consensus.trading.options`: the modes and ``improve_options``;
- :mod:`~mrta_opt.consensus.trading.group`: the group commit (one
  coordinator, a vote from every member);
- :mod:`~mrta_opt.consensus.trading.protocol`: what each agent knows and the
  propose / accept / confirm rounds (:class:`Improver`).
"""

from mrta_opt.consensus.trading.chains import GROUP_KINDS, GroupMove, group_moves
from mrta_opt.consensus.trading.moves import (
    MOVE_KINDS,
    Move,
    MoveKind,
    apply_move,
    best_pair_moves,
    candidate_moves,
    node_distances,
)
from mrta_opt.consensus.trading.protocol import (
    IMPROVE_MODES,
    TOL,
    Improver,
    RoundReport,
    TradeRecord,
    check_improve_options,
)
from mrta_opt.consensus.trading.reorder import HELD_KARP_MAX, held_karp, reorder_route
from mrta_opt.consensus.trading.scoring import (
    REORDER_CANDIDATES,
    REORDER_FLOOR,
    REORDER_MAX_LEN,
    REORDER_POOL,
)
from mrta_opt.consensus.trading.search import neighbourhood_search

__all__ = [
    "GROUP_KINDS",
    "HELD_KARP_MAX",
    "IMPROVE_MODES",
    "MOVE_KINDS",
    "REORDER_CANDIDATES",
    "REORDER_FLOOR",
    "REORDER_MAX_LEN",
    "REORDER_POOL",
    "TOL",
    "GroupMove",
    "Improver",
    "Move",
    "MoveKind",
    "RoundReport",
    "TradeRecord",
    "apply_move",
    "best_pair_moves",
    "candidate_moves",
    "check_improve_options",
    "group_moves",
    "held_karp",
    "neighbourhood_search",
    "node_distances",
    "reorder_route",
]
