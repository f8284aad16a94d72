"""The CBBA auction-consensus engine: agent state, bundle building, consensus, graphs.

The engine owns CBBA's state and rules and knows nothing about how bids are
computed: bidders (:mod:`mrta_opt.bidders`) do that from each agent's local
view. :class:`CbbaEngine` is driven round by round (``reset``/``step``) or
to convergence (``run``); ``solve(problem, "cbba")`` uses it. Phase 3
(:mod:`~mrta_opt.consensus.trading`, ``improve="route" | "trade"``) improves
the agreed allocation by route re-ordering and neighbour trades. A
portfolio (:mod:`~mrta_opt.consensus.portfolio`) runs the engine once per
bidder and keeps the allocation the team agrees is cheapest.
"""

from mrta_opt.consensus.allocation import final_routes
from mrta_opt.consensus.engine import CbbaEngine
from mrta_opt.consensus.graphs import CommGraph, communication_graph
from mrta_opt.consensus.lockstep import step_many
from mrta_opt.consensus.oracle import as_greedy_score
from mrta_opt.consensus.portfolio import CostAgreement, agree_on_cheapest, run_portfolio
from mrta_opt.consensus.results import CbbaResult, StepResult, TradeStepResult
from mrta_opt.consensus.state import NO_AGENT, AgentState
from mrta_opt.consensus.table import LEAVE, RESET, UPDATE, outbids, table_action, table_case
from mrta_opt.consensus.trading import IMPROVE_MODES, Improver, TradeRecord, reorder_route

__all__ = [
    "IMPROVE_MODES",
    "LEAVE",
    "NO_AGENT",
    "RESET",
    "UPDATE",
    "AgentState",
    "CbbaEngine",
    "CbbaResult",
    "CommGraph",
    "CostAgreement",
    "Improver",
    "StepResult",
    "TradeRecord",
    "TradeStepResult",
    "agree_on_cheapest",
    "as_greedy_score",
    "communication_graph",
    "final_routes",
    "outbids",
    "reorder_route",
    "run_portfolio",
    "step_many",
    "table_action",
    "table_case",
]
