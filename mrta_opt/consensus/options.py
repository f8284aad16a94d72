"""Limits of the consensus engine's options, and the checks that weigh one option against another.

Phase 3's options (``improve``, ``improve_options``, ``improve_messages``)
are checked in :mod:`mrta_opt.consensus.trading.options`; the warm start by
:func:`mrta_opt.consensus.state.check_warm_state`.
"""

from __future__ import annotations

from typing import Any

from mrta_opt.errors import InvalidOptionError
from mrta_opt.registry import check_int, check_number

__all__ = ["MAX_ROUNDS", "MAX_TIE_EPS", "check_patience", "check_round_cap", "check_tie_eps"]

#: most consensus rounds a run may be asked for (``max_iterations``, ``patience``): a round
#: of a small world takes about 0.3 ms and of a large one far more, so this is already
#: minutes to hours; a typo beyond it would run for days
MAX_ROUNDS = 10**6

#: ``tie_eps`` is a fraction of the bids' scale (the mission diagonal for the distance
#: bidders); at 1 or more a tie spans a whole bid, every bid ties with "no holder", no agent
#: bids and consensus ends at once with empty bundles
MAX_TIE_EPS = 1.0

_W = "cbba"


def check_tie_eps(value: Any) -> float:
    """``tie_eps`` as a float in ``[0, MAX_TIE_EPS)``, else :class:`InvalidOptionError`."""
    checked = check_number(_W, "tie_eps", value, low=0.0, high=MAX_TIE_EPS, high_open=True)
    assert checked is not None
    return checked


def check_patience(value: Any) -> int | None:
    """``patience`` as an int in ``1 .. MAX_ROUNDS`` or ``None`` (the graph's diameter)."""
    return check_int(_W, "patience", value, minimum=1, maximum=MAX_ROUNDS, allow_none=True)


def check_round_cap(max_iterations: Any, patience: int | None) -> int:
    """``max_iterations`` as an int in ``1 .. MAX_ROUNDS``, and not below ``patience``.

    Convergence needs ``patience`` quiet rounds, so a run capped below it can
    never converge.

    Raises
    ------
    InvalidOptionError
        For a bad ``max_iterations``, or one below an explicit ``patience``.
    """
    cap = check_int(_W, "max_iterations", max_iterations, minimum=1, maximum=MAX_ROUNDS)
    assert cap is not None
    if patience is not None and patience > cap:
        raise InvalidOptionError(
            f"cbba: patience={patience} is above max_iterations={cap}: convergence needs "
            f"{patience} quiet rounds, so the run could never converge (lower patience or "
            "raise max_iterations)"
        )
    return cap
