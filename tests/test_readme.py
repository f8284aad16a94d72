"""The README's Python examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)


def test_readme_has_python_examples():
    assert len(BLOCKS) >= 2


def test_readme_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {}
    for block in BLOCKS:  # later blocks build on earlier ones, as a reader would run them
        exec(compile(block, str(README), "exec"), namespace)
    assert (tmp_path / "solution.json").exists()


@pytest.mark.parametrize(
    "command",
    re.findall(r"^(mrta-opt [^#\n]*?)\s*(?:#.*)?$", README.read_text(encoding="utf-8"), flags=re.M),
)
def test_readme_commands_parse(command):
    from mrta_opt.cli import build_parser

    args = command.split()[1:]
    if "--help" in args or "--version" in args:  # both print and exit by design
        with pytest.raises(SystemExit) as exit_:
            build_parser().parse_args(args)
        assert exit_.value.code == 0
        return
    build_parser().parse_args(args)
