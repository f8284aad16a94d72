"""The registry and solve(): dispatch, options, errors, verification."""

from __future__ import annotations

import pytest

import mrta_opt
from mrta_opt import InvalidOptionError, MethodResult, Problem, UnknownMethodError
from mrta_opt.errors import InvalidSolutionError
from mrta_opt.registry import _REGISTRY, register_method


def test_builtin_methods_are_listed():
    assert {"greedy", "bruteforce"} <= set(mrta_opt.methods())


def test_unknown_method_lists_available():
    p = Problem([[0, 0]], [[1, 1]])
    with pytest.raises(UnknownMethodError, match="available methods: .*greedy"):
        mrta_opt.solve(p, "no-such-method")


def test_unknown_option_is_named():
    p = Problem([[0, 0]], [[1, 1]])
    with pytest.raises(InvalidOptionError, match="does not take option.*colour"):
        mrta_opt.solve(p, "greedy", colour="red")


def test_non_problem_is_rejected():
    with pytest.raises(TypeError, match="Problem"):
        mrta_opt.solve([[0, 0]], "greedy")  # type: ignore[arg-type]


def test_registered_method_output_is_verified():
    @register_method("test-bad-routes")
    def bad(problem: Problem) -> MethodResult:
        """Returns a route that misses a task."""
        return MethodResult(routes=[()] * problem.n_agents)

    try:
        p = Problem([[0, 0]], [[1, 1]])
        with pytest.raises(InvalidSolutionError, match="not assigned"):
            mrta_opt.solve(p, "test-bad-routes")
    finally:
        _REGISTRY.pop("test-bad-routes")


def test_options_come_from_keyword_only_parameters():
    @register_method("test-options")
    def with_options(
        problem: Problem, *, seed: int | None = None, scale: float = 1.0
    ) -> MethodResult:
        """Puts everything on agent 0 and records its options."""
        return MethodResult(
            routes=[tuple(range(problem.n_tasks))] + [()] * (problem.n_agents - 1),
            info={"seed": seed, "scale": scale},
        )

    try:
        p = Problem([[0, 0], [1, 1]], [[1, 1], [2, 2]])
        s = mrta_opt.solve(p, "test-options", seed=3)
        assert s.info == {"seed": 3, "scale": 1.0}
        assert s.method == "test-options" and s.runtime_s >= 0
        with pytest.raises(ValueError, match="already registered"):
            register_method("test-options")(lambda problem: None)
        with pytest.raises(TypeError, match="keyword-only"):
            register_method("test-positional")(lambda problem, seed=None: None)
    finally:
        _REGISTRY.pop("test-options")
