"""The trained bidders shipped in ``mrta_opt/models/``, found without importing torch.

A model is ``NAME.pt`` with its record ``NAME.json``. ``aliases.json`` names
other names for shipped models: ``"learned"`` is the documented default learned
bidder, ``{"learned": {"model": NAME, "weights_sha256": HASH}}``; the hash pins
the weights the alias was chosen with, so a model replaced under the same name
is refused through the alias instead of silently served.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = ["LEARNED", "model_aliases", "shipped_models", "shipped_names"]

#: the alias of the default learned bidder (``solve(p, "cbba", bidder="learned")``)
LEARNED = "learned"


def _folder() -> Any:
    return resources.files("mrta_opt") / "models"


def _models() -> dict[str, Path]:
    folder = _folder()
    if not folder.is_dir():
        return {}
    out = {}
    for item in folder.iterdir():
        name = item.name
        if name.endswith(".pt") and (folder / (name[:-3] + ".json")).is_file():
            out[name[:-3]] = Path(str(item))
    return out


def model_aliases() -> dict[str, dict[str, str]]:
    """``alias -> {"model": NAME, "weights_sha256": HASH}`` from ``models/aliases.json``.

    Aliases whose model is not shipped are left out; a malformed file gives no
    aliases (the test suite checks the shipped one).
    """
    return _aliases(_models())


def _aliases(models: dict[str, Path]) -> dict[str, dict[str, str]]:
    item = _folder() / "aliases.json"
    if not item.is_file():
        return {}
    try:
        doc = json.loads(item.read_text("utf-8"))
    except (OSError, ValueError):
        return {}
    out = {}
    for alias, target in doc.items() if isinstance(doc, dict) else ():
        ok = isinstance(target, dict) and isinstance(target.get("model"), str)
        if ok and target["model"] in models and alias not in models:
            out[alias] = {"model": target["model"],
                          "weights_sha256": str(target.get("weights_sha256", ""))}  # fmt: skip
    return out


def shipped_models() -> dict[str, Path]:
    """Names of the shipped models and their weight files, aliases included (an alias
    maps to its model's file)."""
    models = _models()
    for alias, target in _aliases(models).items():
        models[alias] = models[target["model"]]
    return dict(sorted(models.items()))


def shipped_names() -> list[str]:
    """The shipped names as listed to users: an alias says what it names
    (``"learned (= lstm-gated)"``)."""
    aliases = model_aliases()
    return [f"{n} (= {aliases[n]['model']})" if n in aliases else n for n in shipped_models()]
