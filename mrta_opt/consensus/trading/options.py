"""Phase 3's options: the ``improve`` modes and ``improve_options`` (checked here)."""

from __future__ import annotations

from mrta_opt.consensus.trading.search import SEARCH_ATTEMPTS
from mrta_opt.errors import InvalidOptionError
from mrta_opt.registry import check_bool, check_int

__all__ = [
    "DEFAULT_IMPROVE_ROUNDS",
    "IMPROVE_MODES",
    "IMPROVE_OPTIONS",
    "MAX_CHAIN_TASKS",
    "MAX_SEARCH_ATTEMPTS",
    "check_improve_messages",
    "check_improve_options",
    "check_improve_rounds",
]

IMPROVE_MODES = ("none", "route", "trade", "search")
IMPROVE_OPTIONS = {"chains": True, "chain_tasks": 4, "attempts": SEARCH_ATTEMPTS, "patience": 3}
"""The keys of ``improve_options`` and their defaults."""

#: most ruin-and-recreate attempts one search may make (about 6000 take a second, so this is
#: minutes per search; a typo far beyond it would run for days)
MAX_SEARCH_ATTEMPTS = 10**6

#: most tasks an ejection chain may hand on: a chain of ``k`` tasks passes through ``k + 1``
#: distinct agents, so longer chains need teams beyond a thousand agents, and the chain
#: search loops (and keeps an array) once per length asked for
MAX_CHAIN_TASKS = 1000

#: the ``improve`` modes that ignore each key of ``improve_options`` (given with one of them,
#: the key is refused): ``attempts`` and ``patience`` tune the neighbourhood search of
#: ``"search"`` alone
IGNORED_BY: dict[str, tuple[str, ...]] = {
    "chains": ("none", "route"),
    "chain_tasks": ("none", "route"),
    "attempts": ("none", "route", "trade"),
    "patience": ("none", "route", "trade"),
}

#: the Phase-3 round cap when ``improve_rounds`` is not given
DEFAULT_IMPROVE_ROUNDS = 100

#: the ``improve`` modes that send no Phase-3 message, so have no use for ``improve_messages``
NO_MESSAGES = ("none", "route")


def _not_read(option: str, value: object, improve: str, readers: tuple[str, ...]) -> str:
    """The message for ``option`` given with an ``improve`` mode that does not read it."""
    modes = " or ".join(repr(m) for m in readers)
    return (
        f"cbba: {option}={value!r} is given with improve={improve!r}, which does not read "
        f"it; only improve={modes} uses it (drop {option} or use one of those modes)"
    )


def check_improve_options(options: object, improve: str | None = None) -> dict[str, object]:
    """``improve_options`` checked and completed with the defaults of :data:`IMPROVE_OPTIONS`.

    Parameters
    ----------
    options : dict or None
        The ``improve_options`` given.
    improve : str, optional
        The ``improve`` mode (already checked); a key it ignores
        (:data:`IGNORED_BY`) is refused. ``None``: not checked.

    Raises
    ------
    InvalidOptionError
        For a key not in :data:`IMPROVE_OPTIONS`, a bad value, or a key the
        ``improve`` mode does not read.
    """
    w = "cbba"
    if options is None:
        options = {}
    if not isinstance(options, dict) or not all(k in IMPROVE_OPTIONS for k in options):
        raise InvalidOptionError(
            f"cbba: option improve_options={options!r} is invalid; accepted: None or a dict "
            f"with keys {', '.join(IMPROVE_OPTIONS)}"
        )
    for key in options:
        if improve in IGNORED_BY[key]:
            readers = tuple(m for m in IMPROVE_MODES if m not in IGNORED_BY[key])
            raise InvalidOptionError(
                _not_read(f"improve_options[{key!r}]", options[key], improve, readers)
            )
    out = {**IMPROVE_OPTIONS, **options}
    out["chains"] = check_bool(w, "improve_options['chains']", out["chains"])
    out["chain_tasks"] = check_int(
        w, "improve_options['chain_tasks']", out["chain_tasks"], minimum=2,
        maximum=MAX_CHAIN_TASKS,
    )  # fmt: skip
    out["attempts"] = check_int(
        w, "improve_options['attempts']", out["attempts"], minimum=1, maximum=MAX_SEARCH_ATTEMPTS
    )
    out["patience"] = check_int(w, "improve_options['patience']", out["patience"], minimum=1)
    return out


def check_improve_messages(messages: object, improve: str) -> int | None:
    """``improve_messages`` as an int >= 0 or ``None``, refused with a mode that sends none.

    Raises
    ------
    InvalidOptionError
        For a value that is not ``None`` or an int >= 0, or a budget given
        with an ``improve`` mode of :data:`NO_MESSAGES`.
    """
    budget = check_int("cbba", "improve_messages", messages, minimum=0, allow_none=True)
    if budget is not None and improve in NO_MESSAGES:
        readers = tuple(m for m in IMPROVE_MODES if m not in NO_MESSAGES)
        raise InvalidOptionError(_not_read("improve_messages", budget, improve, readers))
    return budget


def check_improve_rounds(rounds: object, improve: str) -> int:
    """``improve_rounds`` as an int >= 1 (``None``: :data:`DEFAULT_IMPROVE_ROUNDS`),
    refused with ``improve="none"``, which runs no Phase 3.

    Raises
    ------
    InvalidOptionError
        For a value that is not ``None`` or an int >= 1, or one given with
        ``improve="none"``.
    """
    cap = check_int("cbba", "improve_rounds", rounds, minimum=1, allow_none=True)
    if cap is None:
        return DEFAULT_IMPROVE_ROUNDS
    if improve == "none":
        readers = tuple(m for m in IMPROVE_MODES if m != "none")
        raise InvalidOptionError(_not_read("improve_rounds", cap, improve, readers))
    return cap
