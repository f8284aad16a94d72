"""The method registry: every solver registers here; ``solve`` dispatches here.

A method is a function ``f(problem, *, option=default, ...) -> MethodResult``.
Its keyword-only parameters are its options: ``solve`` rejects any other
option by name. Built-in methods live in modules listed in
``_BUILTIN_MODULES``; they register themselves when first needed, so
``import mrta_opt`` stays fast and heavy solvers load only on use.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from mrta_opt.errors import UnknownMethodError
from mrta_opt.problem import Problem
from mrta_opt.solution import Status

__all__ = ["MethodResult", "MethodSpec", "Solver", "get_method", "methods", "register_method"]

# Modules that define the built-in methods (imported lazily, in this order).
_BUILTIN_MODULES: tuple[str, ...] = (
    "mrta_opt.greedy",
    "mrta_opt.bruteforce",
    "mrta_opt.cbba_method",
    "mrta_opt.exact",
    "mrta_opt.pyvrp_method",
)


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
_loaded = False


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


def _load_builtins() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for module in _BUILTIN_MODULES:
        importlib.import_module(module)


def methods() -> tuple[str, ...]:
    """Names of all registered methods, sorted."""
    _load_builtins()
    return tuple(sorted(_REGISTRY))


def method_specs() -> tuple[MethodSpec, ...]:
    """All registered methods with their options and descriptions."""
    _load_builtins()
    return tuple(_REGISTRY[n] for n in sorted(_REGISTRY))


def get_method(name: str) -> MethodSpec:
    """The registered method ``name``.

    Raises
    ------
    UnknownMethodError
        Listing the available methods.
    """
    _load_builtins()
    if not isinstance(name, str) or name not in _REGISTRY:
        raise UnknownMethodError(
            f"unknown method {name!r}; available methods: {', '.join(sorted(_REGISTRY))}"
        )
    return _REGISTRY[name]
