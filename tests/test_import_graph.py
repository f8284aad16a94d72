"""The package's imports form a DAG: modules and packages, lazy imports included.

Every ``import`` statement of every module is read from its source (function
bodies and ``TYPE_CHECKING`` blocks too). Importing ``a.b.c`` also runs the
``__init__`` of ``a.b`` unless the importer lives inside it, so those count.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "mrta_opt"


def _modules(top: str) -> dict[str, Path]:
    base = ROOT / top
    out = {}
    for path in base.rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:k]) for k in range(1, len(parts))]


def _targets(module: str, path: Path, known: dict[str, Path]) -> set[str]:
    """Modules of ``known`` that running ``module`` imports (directly)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module if _is_package(path) else module.rsplit(".", 1)[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                src = ".".join(base + ([node.module] if node.module else []))
            else:
                src = node.module or ""
            names = [src] + [f"{src}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            # the module itself and every package __init__ the import runs first
            for cand in [*_ancestors(name), name]:
                if cand in known and cand != module and cand not in _ancestors(module):
                    found.add(cand)
    return found


def _graph(top: str) -> dict[str, set[str]]:
    known = _modules(top)
    return {m: _targets(m, p, known) for m, p in known.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (as a list of nodes), or ``None``."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def _layer(module: str) -> str:
    """The package-level node: ``mrta_opt.consensus.engine`` -> ``mrta_opt.consensus``."""
    parts = module.split(".")
    return ".".join(parts[:2])


def test_cycle_finder_finds_cycles():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_module_imports_form_a_dag():
    graph = _graph(PACKAGE)
    assert len(graph) > 40
    cycle = _cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_package_imports_form_a_dag():
    layers: dict[str, set[str]] = {}
    for module, targets in _graph(PACKAGE).items():
        if module == PACKAGE:
            continue  # the facade re-exports the public API from every layer
        src = _layer(module)
        layers.setdefault(src, set()).update(
            _layer(t) for t in targets if _layer(t) != src and t != PACKAGE
        )
    cycle = _cycle(layers)
    assert cycle is None, "package import cycle: " + " -> ".join(cycle or [])


def test_no_module_imports_the_facade():
    """Inside the package, nobody imports ``mrta_opt`` itself (it imports everything)."""
    offenders = [m for m, t in _graph(PACKAGE).items() if PACKAGE in t and m != PACKAGE]
    assert offenders == []


@pytest.mark.parametrize("module", ["mrta_opt", "mrta_opt.cli"])
def test_light_imports(module):
    """``import mrta_opt`` and the CLI load no solver layer and no torch."""
    code = (
        f"import sys, {module}; heavy = [m for m in ('torch', 'cvxpy', 'pyomo', 'highspy', "
        "'pulp', 'pyvrp', 'pyscipopt', 'learning') if m in sys.modules]; print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_training_package_is_a_dag_above_the_runtime():
    """``learning`` has no cycle of its own, and no ``mrta_opt`` module imports it."""
    cycle = _cycle(_graph("learning"))
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])
    for module, path in _modules(PACKAGE).items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            assert not any(n.split(".")[0] == "learning" for n in names), module


def test_the_cli_and_missions_work_without_the_studies_extra():
    # pandas comes with the `studies` extra: the core install (the CLI, a mission)
    # must neither import it nor need it
    code = (
        "import sys; sys.modules['pandas'] = None; "
        "import mrta_opt.cli, mrta_opt.dynamic; from mrta_opt import worlds; "
        "m = mrta_opt.dynamic.Mission(worlds.random_problem(3, 6, seed=0)); "
        "m.apply(mrta_opt.dynamic.AgentJoins(start=[1.0, 2.0])); print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.split() == ["ok"], out.stderr
