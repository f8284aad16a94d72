"""The min-sum ST-SR-TA MILP, written once in solver-neutral sparse form.

* :func:`build_model` builds a :class:`MilpModel` (``"dfj"``, ``"flow"``, ``"mtz"``).
* :func:`decode` reads an integer point back as routes (and finds subtours).
* :func:`separate_fractional` / :func:`cut_rows` give the subtour and
  rounded-capacity cuts; they belong to the formulation, not to a backend.
"""

from mrta_opt.formulation.build import FORMULATIONS, build_model
from mrta_opt.formulation.cuts import (
    cut_rows,
    integer_cut_sets,
    separate_fractional,
    set_violation,
)
from mrta_opt.formulation.decode import Decoded, arc_values, decode
from mrta_opt.formulation.model import INF, MilpModel, VarGroup

__all__ = [
    "FORMULATIONS",
    "INF",
    "Decoded",
    "MilpModel",
    "VarGroup",
    "arc_values",
    "build_model",
    "cut_rows",
    "decode",
    "integer_cut_sets",
    "separate_fractional",
    "set_violation",
]
