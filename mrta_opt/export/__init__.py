"""Formats other tools read: VRPLIB (routing solvers such as PyVRP) and CSV of routes.

* :mod:`mrta_opt.export.vrplib`: the open multi-depot problem in the VRPLIB form
  ``pyvrp.read(path, round_func="exact")`` reads, and plain VRPLIB instances read back;
* :mod:`mrta_opt.export.routes_csv`: one row per stop, ``agent, order, task, x, y``.
"""

from mrta_opt.export.instance import split_instance
from mrta_opt.export.routes_csv import read_routes_csv, write_routes_csv
from mrta_opt.export.vrplib import (
    VRPLIB_MAX_LOCATIONS,
    VRPLIB_MAX_MATRIX_LOCATIONS,
    VRPLIB_MAX_WEIGHT,
    VRPLIB_RESOLUTION,
    SolutionFileExistsError,
    read_vrplib,
    vrplib_instance,
    vrplib_unit,
    write_vrplib,
)

__all__ = [
    "VRPLIB_MAX_LOCATIONS",
    "VRPLIB_MAX_MATRIX_LOCATIONS",
    "VRPLIB_MAX_WEIGHT",
    "VRPLIB_RESOLUTION",
    "SolutionFileExistsError",
    "read_routes_csv",
    "read_vrplib",
    "split_instance",
    "vrplib_instance",
    "vrplib_unit",
    "write_routes_csv",
    "write_vrplib",
]
