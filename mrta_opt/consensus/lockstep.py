"""Many engines in lockstep: one round of each, their bid requests answered in batches.

Every engine's round is a request coroutine (:meth:`CbbaEngine.step_requests`).
:func:`step_many` advances all of them together: at each point it collects the
pending request of every engine and hands them to one ``answer`` call, so a
neural bidder evaluates all agents of all worlds in one forward pass.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from mrta_opt.bidders.view import LocalView
from mrta_opt.consensus.engine import CbbaEngine
from mrta_opt.consensus.results import StepResult, TradeStepResult
from mrta_opt.errors import InvalidBidError, InvalidOptionError

__all__ = ["step_many"]


def step_many(
    engines: Sequence[CbbaEngine],
    answer: Callable[[list[tuple[int, LocalView]]], Sequence[Any]],
) -> list[StepResult | TradeStepResult]:
    """Run one round of every engine, answering their requests in batches.

    Parameters
    ----------
    engines : sequence of CbbaEngine
        Engines already ``reset``; each runs exactly one round.
    answer : callable
        ``answer([(engine index, view), ...]) -> [bids, ...]``, one answer
        per request, anything a bidder may return.

    Returns
    -------
    list of StepResult or TradeStepResult
        One per engine, in order (a :class:`TradeStepResult` for an engine in
        Phase 3, which makes no requests).

    Raises
    ------
    InvalidOptionError
        For an entry of ``engines`` that is not a :class:`CbbaEngine`, or an
        ``answer`` that is not callable.
    InvalidBidError
        For an ``answer`` that returns another number of bids than requests.
    """
    for k, e in enumerate(engines):
        if not isinstance(e, CbbaEngine):
            raise InvalidOptionError(
                f"step_many: engines[{k}] is {type(e).__name__}, expected a CbbaEngine"
            )
    if not callable(answer):
        raise InvalidOptionError(f"step_many: answer must be callable, got {answer!r}")
    gens = [e.step_requests() for e in engines]
    results: list[StepResult | TradeStepResult | None] = [None] * len(gens)
    pending: dict[int, LocalView] = {}
    for k, gen in enumerate(gens):
        try:
            pending[k] = next(gen)
        except StopIteration as stop:
            results[k] = stop.value
    while pending:
        keys = list(pending)
        outs = answer([(k, pending[k]) for k in keys])
        if not hasattr(outs, "__len__") or len(outs) != len(keys):
            got = len(outs) if hasattr(outs, "__len__") else type(outs).__name__
            raise InvalidBidError(f"step_many: answer returned {got} bids for {len(keys)} requests")
        pending = {}
        for k, out in zip(keys, outs):
            try:
                pending[k] = gens[k].send(out)
            except StopIteration as stop:
                results[k] = stop.value
    return [r for r in results if r is not None]
