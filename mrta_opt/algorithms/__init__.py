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

from mrta_opt.errors import UnknownMethodError
from mrta_opt.registry import MethodSpec, lookup, registered

__all__ = ["BUILTIN_MODULES", "get_method", "method_specs", "methods"]

#: modules defining the built-in methods (imported lazily, in this order)
BUILTIN_MODULES: tuple[str, ...] = (
    "mrta_opt.algorithms.greedy",
    "mrta_opt.algorithms.bruteforce",
    "mrta_opt.algorithms.cbba",
    "mrta_opt.algorithms.milp",
    "mrta_opt.algorithms.pyvrp",
)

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
        _loaded = True  # only once every module has registered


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
