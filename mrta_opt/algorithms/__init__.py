"""The registered methods, one module each, named after the method.

==============  ===================================  ==========================================
method          module                               engine it drives
==============  ===================================  ==========================================
``milp``        :mod:`mrta_opt.algorithms.milp`      :mod:`mrta_opt.cut_loop`, ``formulation/``,
                                                     ``backends/``
``cbba``        :mod:`mrta_opt.algorithms.cbba`      ``consensus/`` and ``bidders/``
``greedy``      :mod:`mrta_opt.algorithms.greedy`    :mod:`mrta_opt.heuristics.insertion`
``bruteforce``  :mod:`mrta_opt.algorithms.bruteforce` its own exhaustive DP
``pyvrp``       :mod:`mrta_opt.algorithms.pyvrp`     PyVRP (extra ``pyvrp``)
==============  ===================================  ==========================================

The modules load on first use (:func:`method_specs`, :func:`get_method`), so
``import mrta_opt`` stays light and heavy solvers load only when asked for.
The package is ``algorithms`` rather than ``methods`` because
``mrta_opt.methods()`` is the public function that lists them.
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Mapping
from typing import Any

from mrta_opt.errors import InvalidOptionError, UnknownMethodError
from mrta_opt.registry import MethodSpec, lookup, registered, set_thread_safety

__all__ = [
    "BUILTIN_MODULES", "NOT_THREAD_SAFE_BACKENDS", "check_request", "get_method", "method_specs",
    "methods",
]  # fmt: skip

#: modules defining the built-in methods (imported lazily, in this order)
BUILTIN_MODULES: tuple[str, ...] = (
    "mrta_opt.algorithms.greedy",
    "mrta_opt.algorithms.bruteforce",
    "mrta_opt.algorithms.cbba",
    "mrta_opt.algorithms.milp",
    "mrta_opt.algorithms.pyvrp",
)

#: milp backends whose solves ``solve`` runs one at a time (see docs/design.md, Concurrency)
NOT_THREAD_SAFE_BACKENDS = frozenset({"pyomo"})

_lock = threading.RLock()
_loaded = False


def _load_builtins() -> None:
    """Import every built-in method module once; safe to call from many threads."""
    global _loaded
    if _loaded:
        return
    with _lock:
        if _loaded:
            return
        for module in BUILTIN_MODULES:
            importlib.import_module(module)
        spec = lookup("milp")
        if spec is not None and spec.thread_safe is True:
            set_thread_safety("milp", _milp_thread_safe)
        _loaded = True  # only once every module has registered


def _milp_thread_safe(options: Mapping[str, Any]) -> bool:
    """Pyomo's model and solver plugins are process-global: 4 threads deadlock."""
    backend = options.get("backend")  # any value: milp itself rejects bad ones
    return not (isinstance(backend, str) and backend in NOT_THREAD_SAFE_BACKENDS)


def methods() -> tuple[str, ...]:
    """Names of all registered methods, sorted."""
    _load_builtins()
    return tuple(sorted(registered()))


def method_specs() -> tuple[MethodSpec, ...]:
    """All registered methods with their options and descriptions."""
    _load_builtins()
    specs = registered()
    return tuple(specs[n] for n in sorted(specs))


def get_method(name: str) -> MethodSpec:
    """The registered method ``name``.

    Raises
    ------
    UnknownMethodError
        Listing the available methods.
    """
    _load_builtins()
    spec = lookup(name)
    if spec is None:
        raise UnknownMethodError(
            f"unknown method {name!r}; available methods: {', '.join(methods())}"
        )
    return spec


def check_request(method: str, options: Mapping[str, Any], where: str | None = None) -> MethodSpec:
    """What ``solve(p, method, **options)`` would refuse before solving, refused now.

    The option names for every method, and for ``milp`` the values too
    (:func:`~mrta_opt.milp_options.check_milp_options`); ``where`` (a
    command, an argument) starts the message when given.

    Raises
    ------
    UnknownMethodError
        If ``method`` is not registered.
    InvalidOptionError
        For an option the method does not take, or (``milp``) a bad value.
    """
    spec = get_method(method)
    spec.check_option_names(options, where)
    if method == "milp":
        from mrta_opt.milp_options import check_milp_options

        try:
            check_milp_options(**options)
        except InvalidOptionError as exc:
            raise InvalidOptionError(f"{where}: {exc}" if where else str(exc)) from None
    return spec
