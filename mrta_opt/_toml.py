"""The one TOML reader of config files: :mod:`tomllib` (Python 3.11+), else ``tomli``.

``pyproject.toml`` declares ``tomli`` for Python < 3.11 only, so every config
reader (studies, training) imports TOML through here.
"""

from __future__ import annotations

import os
import sys
from typing import Any

from mrta_opt.errors import DataFormatError, SolverUnavailableError
from mrta_opt.files import read_regular_text

__all__ = ["load_toml", "loads_toml"]

if sys.version_info >= (3, 11):
    import tomllib as _toml
else:  # pragma: no cover - Python 3.10
    try:
        import tomli as _toml
    except ModuleNotFoundError:
        _toml = None


def loads_toml(text: str, where: str = "TOML document") -> dict[str, Any]:
    """Parse TOML ``text``; ``where`` names it in errors.

    Raises
    ------
    DataFormatError
        For text that is not valid TOML (the parser's message, one line), or
        nested too deeply for the parser.
    SolverUnavailableError
        On Python 3.10 without the ``tomli`` package.
    """
    if _toml is None:  # pragma: no cover - Python 3.10 without tomli
        raise SolverUnavailableError(
            f"{where}: reading TOML on Python < 3.11 needs the tomli package (pip install tomli)"
        )
    try:
        return _toml.loads(text)
    except _toml.TOMLDecodeError as exc:
        raise DataFormatError(f"{where}: not valid TOML: {exc}") from None
    except RecursionError:  # the parser recurses once per level of nested arrays / tables
        raise DataFormatError(f"{where}: not valid TOML: nested too deeply") from None


def load_toml(path: str | os.PathLike[str], role: str = "config") -> dict[str, Any]:
    """Read and parse the TOML file ``path`` (a regular file only, see :mod:`mrta_opt.files`)."""
    return loads_toml(read_regular_text(path, role), str(path))
