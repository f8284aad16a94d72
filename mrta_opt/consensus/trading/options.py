"""Phase 3's options: the ``improve`` modes and ``improve_options`` (checked here)."""

from __future__ import annotations

from mrta_opt.consensus.trading.search import SEARCH_ATTEMPTS
from mrta_opt.errors import InvalidOptionError
from mrta_opt.registry import check_bool, check_int

__all__ = ["IMPROVE_MODES", "IMPROVE_OPTIONS", "MAX_SEARCH_ATTEMPTS", "check_improve_options"]

IMPROVE_MODES = ("none", "route", "trade", "search")
IMPROVE_OPTIONS = {"chains": True, "chain_tasks": 4, "attempts": SEARCH_ATTEMPTS, "patience": 3}
"""The keys of ``improve_options`` and their defaults."""

#: most ruin-and-recreate attempts one search may make (about 6000 take a second, so this is
#: minutes per search; a typo far beyond it would run for days)
MAX_SEARCH_ATTEMPTS = 10**6


def check_improve_options(options: object) -> dict[str, object]:
    """``improve_options`` checked and completed with the defaults of :data:`IMPROVE_OPTIONS`.

    Raises
    ------
    InvalidOptionError
        For a key not in :data:`IMPROVE_OPTIONS` or a bad value.
    """
    w = "cbba"
    if options is None:
        options = {}
    if not isinstance(options, dict) or not all(k in IMPROVE_OPTIONS for k in options):
        raise InvalidOptionError(
            f"cbba: option improve_options={options!r} is invalid; accepted: None or a dict "
            f"with keys {', '.join(IMPROVE_OPTIONS)}"
        )
    out = {**IMPROVE_OPTIONS, **options}
    out["chains"] = check_bool(w, "improve_options['chains']", out["chains"])
    out["chain_tasks"] = check_int(
        w, "improve_options['chain_tasks']", out["chain_tasks"], minimum=2
    )
    out["attempts"] = check_int(
        w, "improve_options['attempts']", out["attempts"], minimum=1, maximum=MAX_SEARCH_ATTEMPTS
    )
    out["patience"] = check_int(w, "improve_options['patience']", out["patience"], minimum=1)
    return out
