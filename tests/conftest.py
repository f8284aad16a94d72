"""Shared fixtures and settings for the test suite.

Hypothesis profiles (``HYPOTHESIS_PROFILE=<name> python -m pytest``):

``repeatable`` (the default)
    Derandomised, with no example database: every run on every machine
    checks the same examples, so a red test is red everywhere.
``fuzz``
    For maintainers hunting new failures: ten times the examples, fresh
    random seeds on every run, and failing examples kept in
    ``.hypothesis/`` so a rerun replays them first. Run it before a release
    and turn every failure it finds into a fix (and, where it helps, an
    explicit ``@example`` so the repeatable profile checks it too).
"""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

from hypothesis import settings
from hypothesis.database import DirectoryBasedExampleDatabase

settings.register_profile(
    "repeatable", max_examples=60, deadline=None, derandomize=True, database=None
)
settings.register_profile(
    "fuzz",
    max_examples=600,
    deadline=None,
    derandomize=False,
    database=DirectoryBasedExampleDatabase(".hypothesis/examples"),
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))


@pytest.fixture(scope="session")
def solved_set(tmp_path_factory):
    """Build a dataset file of validation-style worlds solved to proven optimality.

    ``solved_set(name, n_agents, n_worlds, seed, capacity)`` returns its path.
    """
    from mrta_opt import worlds
    from mrta_opt.dataset_builder import build_dataset

    def build(name: str, n_agents: int, n_worlds: int, seed: int, capacity: str) -> str:
        folder = tmp_path_factory.mktemp("data")
        problems = worlds.validation_set(n_agents, n_worlds, seed=seed, capacity=capacity)
        build_dataset(name, problems, cache_dir=folder, workers=1, progress=False)
        return str(folder / f"{name}.json")

    return build


@pytest.fixture
def benchmark_script():
    """A loader of ``benchmarks/<name>.py`` as a module (the scripts are not a package)."""
    import importlib.util
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "benchmarks"

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, folder / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load
