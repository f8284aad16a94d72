"""The trained bidders shipped in ``mrta_opt/models/``, found without importing torch."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["shipped_models"]


def shipped_models() -> dict[str, Path]:
    """Names of the shipped models (``NAME.pt`` with its ``NAME.json``) and their weights."""
    folder = resources.files("mrta_opt") / "models"
    if not folder.is_dir():
        return {}
    out = {}
    for item in folder.iterdir():
        name = item.name
        if name.endswith(".pt") and (folder / (name[:-3] + ".json")).is_file():
            out[name[:-3]] = Path(str(item))
    return dict(sorted(out.items()))
