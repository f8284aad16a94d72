"""Exceptions raised by mrta-opt, all derived from :class:`MrtaError`."""

from __future__ import annotations


class MrtaError(Exception):
    """Base class of every error mrta-opt raises on purpose."""


class InvalidProblemError(MrtaError, ValueError):
    """The problem data is malformed or the instance is infeasible."""


class InvalidSolutionError(MrtaError, ValueError):
    """A solution does not fit its problem (missing task, capacity exceeded, ...)."""


class UnknownMethodError(MrtaError, KeyError):
    """``solve`` was asked for a method that is not registered."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class InvalidOptionError(MrtaError, TypeError):
    """A method received an option it does not take, or a bad option value."""


class SolverUnavailableError(MrtaError, RuntimeError):
    """An optional solver or library needed by a method is not installed."""


class ProblemTooLargeError(MrtaError, ValueError):
    """The method refuses an instance larger than it can handle."""


class DataFormatError(MrtaError, ValueError):
    """A file is corrupt, has the wrong schema version, or does not fit its problem."""


class PathError(DataFormatError):
    """A path names what the toolkit will not read or write as a data file.

    A FIFO, device, socket or folder where a file is expected, an output
    that is the input being read, a path under a regular file, an empty name
    or one holding a NUL.
    """


class CommunicationGraphError(MrtaError, ValueError):
    """A communication graph is malformed or disconnected."""


class InvalidBidError(MrtaError, ValueError):
    """A bidder returned bids that are not real numbers or ``+inf`` (NaN, ``-inf``, complex)."""


class ModelFormatError(DataFormatError):
    """A trained-model file is missing, corrupt, or of another architecture or observation."""


class InvalidGraphError(CommunicationGraphError, InvalidOptionError):
    """A ``graph`` option is malformed: unknown name, wrong shape, type or entries."""
