"""``mrta_opt.lower_bound``: a light entry point (the solver layer loads on first call)."""

from __future__ import annotations

from mrta_opt.problem import Problem

__all__ = ["lower_bound"]


def lower_bound(
    problem: Problem,
    relaxation: str = "lp+cuts",
    *,
    formulation: str = "dfj",
    backend: str = "highs",
    solver: str | None = None,
    time_limit: float | None = None,
) -> float:
    """A valid lower bound on the optimal cost of ``problem``.

    Parameters
    ----------
    problem : Problem
        The instance.
    relaxation : {'assignment', 'lp', 'lp+cuts'}
        ``"assignment"``: every task gets a distinct cheapest predecessor
        (degree rows only, a linear assignment); ``"lp"``: the LP relaxation
        of ``formulation``; ``"lp+cuts"``: the LP after the root cut loop
        (subtour and rounded-capacity cuts), the strongest.
    formulation : {'dfj', 'flow', 'mtz', 'load'}
        Model whose LP is used.
    backend, solver : str
        As for ``solve(p, "milp", ...)``.
    time_limit : float, optional
        Stop the cut loop early; the bound stays valid.

    Returns
    -------
    float
        Never above the optimum (up to the LP solver's tolerance, ~1e-9).

    Examples
    --------
    >>> from mrta_opt import worlds
    >>> p = worlds.random_problem(3, 9, seed=0)
    >>> lower_bound(p, "assignment") <= lower_bound(p, "lp+cuts")
    True
    """
    from mrta_opt.exact import lower_bound as _lower_bound

    return _lower_bound(
        problem,
        relaxation,
        formulation=formulation,
        backend=backend,
        solver=solver,
        time_limit=time_limit,
    )
