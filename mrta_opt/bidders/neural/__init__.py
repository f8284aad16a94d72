"""Neural bidders: the observation ``Phi``, the bid networks and trained models.

This subpackage imports torch; ``import mrta_opt`` and every classic method do
not. ``solve(p, "cbba", bidder="lstm")`` loads a shipped model by name,
``bidder="path/to/model.pt"`` any saved one (see :mod:`.store`).

- :mod:`.observation`: ``observe(view)`` -> ``(agents, tasks, F)`` features (numpy).
- :mod:`.nets`: NAM, LSTM, Set Transformer and hybrid networks (torch).
- :mod:`.bidder`: :class:`NeuralBidder`, residual or paper form, warped or not.
- :mod:`.store`: save and load weights with their JSON record.
"""

from mrta_opt.bidders.neural.bidder import NeuralBidder, learned_bids, run_net
from mrta_opt.bidders.neural.nets import ARCHITECTURES, BidNet, build_net
from mrta_opt.bidders.neural.observation import (
    FEATURES,
    LEGACY_OBS_VERSIONS,
    N_FEATURES,
    OBS_VERSION,
    OBS_VERSIONS,
    TEAM_OBS_VERSION,
    Observation,
    features_of,
    observe,
    observe_many,
)
from mrta_opt.bidders.neural.store import (
    load_bidder,
    load_net,
    model_record,
    save_model,
    shipped_models,
)

__all__ = [
    "ARCHITECTURES",
    "FEATURES",
    "LEGACY_OBS_VERSIONS",
    "N_FEATURES",
    "OBS_VERSION",
    "OBS_VERSIONS",
    "TEAM_OBS_VERSION",
    "BidNet",
    "NeuralBidder",
    "Observation",
    "build_net",
    "features_of",
    "learned_bids",
    "load_bidder",
    "load_net",
    "model_record",
    "observe",
    "observe_many",
    "run_net",
    "save_model",
    "shipped_models",
]
