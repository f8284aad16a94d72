"""The method registry: every solver registers here.

A method is a function ``f(problem, *, option=default, ...) -> MethodResult``.
Its keyword-only parameters are its options: ``solve`` rejects any other
option by name. This module only holds registrations; the catalogue that
loads the built-in methods (:mod:`mrta_opt.algorithms`) sits above it, so the
registry imports no method.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from mrta_opt.problem import Problem
from mrta_opt.solution import Status

__all__ = ["MethodResult", "MethodSpec", "Solver", "lookup", "register_method", "registered"]

@dataclass(frozen=True)
class MethodResult:
    """What a method hands back to ``solve``; the cost is computed there.

    Attributes
    ----------
    routes : sequence of sequences of int
        One ordered route per agent.
    status : Status
        Outcome; ``optimal`` only when proven.
    bound : float or None
        A valid lower bound on the optimum, if known.
    iterations, messages : int or None
        Consensus accounting, for decentralised methods.
    info : dict
        Free-form details recorded in ``Solution.info``.
    """

    routes: Sequence[Sequence[int]]
    status: Status = Status.FEASIBLE
    bound: float | None = None
    iterations: int | None = None
    messages: int | None = None
    info: dict[str, Any] = field(default_factory=dict)


class Solver(Protocol):
    """The callable a method registers: keyword-only parameters are its options."""

    def __call__(self, problem: Problem, /, **options: Any) -> MethodResult: ...


@dataclass(frozen=True)
class MethodSpec:
    """A registered method: its name, callable, option defaults and summary."""

    name: str
    func: Solver
    options: dict[str, Any]
    description: str


_REGISTRY: dict[str, MethodSpec] = {}


def _options_of(func: Callable[..., Any]) -> dict[str, Any]:
    params = list(inspect.signature(func).parameters.values())
    if not params or params[0].kind not in (
        inspect.Parameter.POSITIONAL_ONLY,
        inspect.Parameter.POSITIONAL_OR_KEYWORD,
    ):
        raise TypeError(f"{func!r} must take the problem as its first positional argument")
    opts = {}
    for p in params[1:]:
        if p.kind is not inspect.Parameter.KEYWORD_ONLY:
            raise TypeError(f"{func!r}: option {p.name!r} must be keyword-only")
        opts[p.name] = None if p.default is inspect.Parameter.empty else p.default
    return opts


def register_method(
    name: str, *, description: str = "", replace: bool = False
) -> Callable[[Callable[..., MethodResult]], Callable[..., MethodResult]]:
    """Register a solver function under ``name`` (decorator).

    Parameters
    ----------
    name : str
        The name passed as ``solve(problem, method=name)``.
    description : str, optional
        One line shown by ``mrta-opt methods``; defaults to the docstring's first line.
    replace : bool, optional
        Allow overriding an existing registration.
    """

    def decorate(func: Callable[..., MethodResult]) -> Callable[..., MethodResult]:
        if name in _REGISTRY and not replace and _REGISTRY[name].func is not func:
            raise ValueError(f"method {name!r} is already registered")
        doc = description or (inspect.getdoc(func) or "").split("\n", 1)[0]
        _REGISTRY[name] = MethodSpec(name, func, _options_of(func), doc)
        return func

    return decorate


def registered() -> dict[str, MethodSpec]:
    """A snapshot of the registrations so far (built-ins load through
    :func:`mrta_opt.algorithms.method_specs`)."""
    return dict(_REGISTRY)


def lookup(name: str) -> MethodSpec | None:
    """The registration of ``name``, or ``None``."""
    return _REGISTRY.get(name) if isinstance(name, str) else None
