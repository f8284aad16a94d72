"""mrta-opt: exact, decentralised and learned multi-robot task allocation.

The public API::

    import mrta_opt
    p = mrta_opt.Problem(agents=[[0, 0], [5, 5]], tasks=[[1, 1], [4, 4]], capacity=None)
    s = mrta_opt.solve(p, method="greedy")
    s.verify(p)
"""

from mrta_opt import worlds
from mrta_opt.algorithms import methods
from mrta_opt.bounds import lower_bound
from mrta_opt.consensus import CbbaEngine
from mrta_opt.datasets import Dataset
from mrta_opt.errors import (
    DataFormatError,
    InvalidBidError,
    InvalidOptionError,
    InvalidProblemError,
    InvalidSolutionError,
    MrtaError,
    PathError,
    ProblemTooLargeError,
    SolverUnavailableError,
    UnknownMethodError,
)
from mrta_opt.io import SolvedInstance, load, save
from mrta_opt.problem import Problem
from mrta_opt.registry import MethodResult, Solver, register_method
from mrta_opt.solution import Solution, Status
from mrta_opt.solve import solve

__version__ = "0.1.0"

__all__ = [
    "CbbaEngine",
    "DataFormatError",
    "Dataset",
    "InvalidBidError",
    "InvalidOptionError",
    "InvalidProblemError",
    "InvalidSolutionError",
    "MethodResult",
    "MrtaError",
    "PathError",
    "Problem",
    "ProblemTooLargeError",
    "Solution",
    "SolvedInstance",
    "Solver",
    "SolverUnavailableError",
    "Status",
    "UnknownMethodError",
    "__version__",
    "load",
    "lower_bound",
    "methods",
    "register_method",
    "save",
    "solve",
    "worlds",
]
