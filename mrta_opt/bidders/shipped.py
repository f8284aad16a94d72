"""The trained bidders shipped in ``mrta_opt/models/``, found without importing torch.

A model is ``NAME.pt`` with its record ``NAME.json``. ``aliases.json`` names
other names for shipped models: ``"learned"`` is the documented default learned
bidder, ``{"learned": {"model": NAME, "weights_sha256": HASH}}``; the hash pins
the weights the alias was chosen with, so a model replaced under the same name
is refused through the alias instead of silently served.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from mrta_opt.files import settled_identity

__all__ = ["LEARNED", "model_aliases", "shipped_models", "shipped_names"]

#: the alias of the default learned bidder (``solve(p, "cbba", bidder="learned")``)
LEARNED = "learned"


def _folder() -> Any:
    return resources.files("mrta_opt") / "models"


#: path -> (the identity it was read with, what was read); see _unless_changed
_memo: dict[str, tuple[tuple[int, ...], Any]] = {}
_MEMO_SIZE = 8
_memo_lock = threading.Lock()


def _unless_changed(path: str, read: Callable[[], Any], *, folder: bool = False) -> Any:
    """``read()``, or what it returned last time for ``path`` while the file (or the
    folder's entries) keeps a settled identity (:func:`mrta_opt.files.settled_identity`)."""
    stamp = settled_identity(path, folder=folder)
    hit = _memo.get(path)
    if stamp is not None and hit is not None and hit[0] == stamp:
        return hit[1]
    value = read()
    if stamp is not None:
        with _memo_lock:
            _memo[path] = (stamp, value)
            while len(_memo) > _MEMO_SIZE:
                _memo.pop(next(iter(_memo)))
    return value


def _models() -> dict[str, Path]:
    """The shipped ``NAME -> NAME.pt``, listed again only when the folder changes."""
    folder = _folder()
    return dict(_unless_changed(str(folder), lambda: _list_models(folder), folder=True))


def _list_models(folder: Any) -> dict[str, Path]:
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
    doc = _read_aliases(_folder() / "aliases.json")
    out = {}
    for alias, target in doc.items() if isinstance(doc, dict) else ():
        ok = isinstance(target, dict) and isinstance(target.get("model"), str)
        if ok and target["model"] in models and alias not in models:
            out[alias] = {"model": target["model"],
                          "weights_sha256": str(target.get("weights_sha256", ""))}  # fmt: skip
    return out


def _read_aliases(item: Any) -> Any:
    """The parsed ``aliases.json`` (``{}`` if missing or malformed), read again only
    when the file changes."""

    def read() -> Any:
        if not item.is_file():
            return {}
        try:
            return json.loads(item.read_text("utf-8"))
        except (OSError, ValueError):
            return {}

    return _unless_changed(str(item), read)


def shipped_models() -> dict[str, Path]:
    """Names of the shipped models and their weight files, aliases included (an alias
    maps to its model's file)."""
    models = _models()
    for alias, target in _aliases(models).items():
        models[alias] = models[target["model"]]
    return dict(sorted(models.items()))


def shipped_names() -> list[str]:
    """The shipped names as listed to users: an alias says what it names
    (``"learned (= lstm-gated-report)"``)."""
    aliases = model_aliases()
    return [f"{n} (= {aliases[n]['model']})" if n in aliases else n for n in shipped_models()]
