"""The method registry: every solver registers here.

A method is a function ``f(problem, *, option=default, ...) -> MethodResult``.
Its keyword-only parameters are its options: ``solve`` rejects any other
option by name. This module only holds registrations; the catalogue that
loads the built-in methods (:mod:`mrta_opt.algorithms`) sits above it, so the
registry imports no method.
"""

from __future__ import annotations

import decimal
import inspect
import math
import numbers
import re
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from dataclasses import replace as replace_spec
from typing import Any, Protocol

import numpy as np

from mrta_opt.errors import InvalidOptionError
from mrta_opt.problem import Problem
from mrta_opt.solution import Status

__all__ = [
    "MethodResult",
    "MethodSpec",
    "Solver",
    "check_bool",
    "check_choice",
    "check_int",
    "check_number",
    "lookup",
    "register_method",
    "registered",
    "set_thread_safety",
]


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
    """A registered method: its name, callable, option defaults and summary.

    ``thread_safe`` says whether two solves may run at once in one process:
    ``True``, ``False``, or a function of the options (e.g. a backend that
    is not thread-safe). ``solve`` runs the solves that are not one at a
    time per method (:meth:`lock_for`).
    """

    name: str
    func: Solver
    options: dict[str, Any]
    description: str
    thread_safe: bool | Callable[[Mapping[str, Any]], bool] = True

    def is_thread_safe(self, options: Mapping[str, Any]) -> bool:
        """Whether a solve with ``options`` may run alongside other solves."""
        rule = self.thread_safe
        return bool(rule(options) if callable(rule) else rule)

    def check_option_names(self, names: Iterable[str], where: str | None = None) -> None:
        """:class:`InvalidOptionError` for any of ``names`` this method does not take.

        ``where`` (a command, a flag) starts the message when given.
        """
        unknown = sorted(set(names) - set(self.options))
        if unknown:
            allowed = ", ".join(sorted(self.options)) or "none"
            raise InvalidOptionError(
                (f"{where}: " if where else "")
                + f"method {self.name!r} does not take option(s) {', '.join(unknown)}; "
                f"its options are: {allowed}"
            )

    def lock_for(self, options: Mapping[str, Any]) -> AbstractContextManager[Any]:
        """The lock a solve with ``options`` holds: this method's, or none if thread-safe."""
        if self.is_thread_safe(options):
            return nullcontext()
        with _LOCKS_GUARD:
            return _LOCKS.setdefault(self.name, threading.RLock())


_REGISTRY: dict[str, MethodSpec] = {}
_LOCKS: dict[str, threading.RLock] = {}
_LOCKS_GUARD = threading.Lock()


# -- option checks shared by the methods ---------------------------------------------
def _bad(where: str, name: str, value: Any, accepted: str) -> InvalidOptionError:
    prefix = f"{where}: " if where else ""
    try:
        shown = repr(value)
    except Exception:  # a value whose repr raises is still named by its type
        shown = f"<{type(value).__name__}>"
    if len(shown) > 60:
        shown = shown[:45] + "..." + shown[-12:]
    return InvalidOptionError(f"{prefix}option {name}={shown} is invalid; accepted: {accepted}")


def _is_integer(value: Any) -> bool:
    """A Python int of any size or a numpy integer, but not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _as_real(value: Any) -> float | None:
    """``value`` as a float if it is a real number, else ``None``.

    Real numbers are Python ints of any size, floats, numpy integer and
    floating scalars of every width, :class:`fractions.Fraction` (any
    :class:`numbers.Real`) and :class:`decimal.Decimal`. Booleans, complex
    numbers, strings and objects whose ``__float__`` raises are not. A value
    too large for a float becomes ``+-inf``; NaN stays NaN.
    """
    if isinstance(value, (bool, np.bool_)):
        return None
    if not isinstance(value, (numbers.Real, decimal.Decimal, np.integer, np.floating)):
        return None
    try:
        return float(value)
    except OverflowError:  # an int beyond the float range
        return math.inf if value > 0 else -math.inf
    except Exception:  # a Real whose __float__ raises is not a usable number
        return None


def check_int(
    where: str,
    name: str,
    value: Any,
    *,
    minimum: int | None = None,
    maximum: int | None = None,
    allow_none: bool = False,
) -> int | None:
    """``value`` as an int, or :class:`InvalidOptionError` naming the option.

    Python ints of any size and numpy integers are accepted; booleans,
    floats (even ``2.0``), ``Fraction``, ``Decimal`` and strings are rejected.

    Parameters
    ----------
    where : str
        The method (or command) the option belongs to, for the message.
    name : str
        The option's name.
    value : object
        What was given.
    minimum : int, optional
        Smallest accepted value.
    maximum : int, optional
        Largest accepted value.
    allow_none : bool
        Accept ``None`` (returned as is).

    Returns
    -------
    int or None
    """
    if value is None and allow_none:
        return None
    ok = _is_integer(value)
    if (not ok or (minimum is not None and int(value) < minimum)
            or (maximum is not None and int(value) > maximum)):  # fmt: skip
        bounds = [f">= {minimum}" if minimum is not None else "",
                  f"<= {maximum}" if maximum is not None else ""]  # fmt: skip
        accepted = " ".join(["an integer", " and ".join(b for b in bounds if b)]).strip()
        raise _bad(where, name, value, accepted + (" or None" if allow_none else ""))
    return int(value)


def check_number(
    where: str,
    name: str,
    value: Any,
    *,
    low: float = -np.inf,
    high: float = np.inf,
    low_open: bool = False,
    high_open: bool = False,
    allow_none: bool = False,
    allow_inf: bool = False,
) -> float | None:
    """``value`` as a float within ``[low, high]`` (ends open as asked), else
    :class:`InvalidOptionError` naming the option and the accepted range.

    Any real number is accepted (ints of any size, numpy scalars of every
    width, ``Fraction``, ``Decimal``); booleans, strings, complex numbers,
    objects whose ``__float__`` raises, NaN and (unless ``allow_inf``)
    infinities, including ints too large for a float, are rejected.

    Parameters
    ----------
    where, name : str
        Method and option, for the message.
    value : object
        What was given.
    low, high : float
        The accepted range.
    low_open, high_open : bool
        Exclude the end.
    allow_none : bool
        Accept ``None`` (returned as is).
    allow_inf : bool
        Accept ``+-inf`` when the range holds it.

    Returns
    -------
    float or None
    """
    if value is None and allow_none:
        return None
    v = _as_real(value)
    ok = v is not None and not math.isnan(v)
    if v is not None and ok:
        ok = (allow_inf or math.isfinite(v)) and (v > low if low_open else v >= low)
        ok = ok and (v < high if high_open else v <= high)
    if not ok:
        kind = "a number" if allow_inf else "a finite number"
        if np.isinf(high) and not np.isinf(low):
            accepted = f"{kind} {'>' if low_open else '>='} {low:g}"
        elif np.isinf(low) and np.isinf(high):
            accepted = kind
        else:
            lo, hi = "(" if low_open else "[", ")" if high_open else "]"
            accepted = f"{kind} in {lo}{low:g}, {high:g}{hi}"
        accepted += " or None" if allow_none else ""
        raise _bad(where, name, value, accepted)
    assert v is not None
    return v


def check_bool(where: str, name: str, value: Any) -> bool:
    """``value`` if it is a bool (``True``/``False``), else :class:`InvalidOptionError`."""
    if not isinstance(value, (bool, np.bool_)):
        raise _bad(where, name, value, "True or False")
    return bool(value)


def check_choice(where: str, name: str, value: Any, choices: Sequence[Any]) -> Any:
    """``value`` if it is one of ``choices``, else :class:`InvalidOptionError` listing them."""
    if not isinstance(value, (str, type(None))) or value not in choices:
        raise _bad(where, name, value, "one of " + ", ".join(repr(c) for c in choices))
    return value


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
    name: str,
    *,
    description: str = "",
    replace: bool = False,
    thread_safe: bool | Callable[[Mapping[str, Any]], bool] = True,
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
    thread_safe : bool or callable, optional
        Whether solves may run concurrently in one process (default ``True``),
        or a function of the options deciding it; ``solve`` serialises the
        others per method.

    Raises
    ------
    InvalidOptionError
        For a name that is not a plain word (letters, digits, ``_``, ``-``,
        ``.``), a description that is not text, ``replace`` or
        ``thread_safe`` of the wrong kind, or a decorated object that is not
        a function.
    """
    if not isinstance(name, str) or re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.\-]*", name) is None:
        raise InvalidOptionError(f"register_method: name must be a plain word, got {name!r}")
    if not isinstance(description, str):
        raise InvalidOptionError(f"register_method: description must be text, got {description!r}")
    check_bool("register_method", "replace", replace)
    if not (isinstance(thread_safe, bool) or callable(thread_safe)):
        raise InvalidOptionError(
            f"register_method: thread_safe must be a bool or a function of the options, "
            f"got {thread_safe!r}"
        )

    def decorate(func: Callable[..., MethodResult]) -> Callable[..., MethodResult]:
        if not callable(func):
            raise InvalidOptionError(
                f"register_method({name!r}) decorates a function, got {type(func).__name__}"
            )
        if name in _REGISTRY and not replace and _REGISTRY[name].func is not func:
            raise ValueError(f"method {name!r} is already registered")
        doc = description or (inspect.getdoc(func) or "").split("\n", 1)[0]
        _REGISTRY[name] = MethodSpec(name, func, _options_of(func), doc, thread_safe)
        return func

    return decorate


def registered() -> dict[str, MethodSpec]:
    """A snapshot of the registrations so far (built-ins load through
    :func:`mrta_opt.algorithms.method_specs`)."""
    return dict(_REGISTRY)


def set_thread_safety(name: str, thread_safe: bool | Callable[[Mapping[str, Any]], bool]) -> None:
    """Declare whether the registered method ``name`` may solve concurrently."""
    spec = _REGISTRY[name]
    _REGISTRY[name] = replace_spec(spec, thread_safe=thread_safe)


def lookup(name: str) -> MethodSpec | None:
    """The registration of ``name``, or ``None``."""
    return _REGISTRY.get(name) if isinstance(name, str) else None
