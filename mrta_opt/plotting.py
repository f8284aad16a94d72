"""Route plots: a solution's agents, tasks and routes drawn with matplotlib.

matplotlib is imported when a plot is drawn, not when this module is.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise
from typing import TYPE_CHECKING, Any

import numpy as np

from mrta_opt.errors import InvalidOptionError, InvalidSolutionError
from mrta_opt.problem import Problem, require_problem

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = ["agent_color", "plot_routes"]


def _is_flag(value: Any) -> bool:
    """``True`` or ``False`` (a numpy bool too), not another truthy or falsy value."""
    return isinstance(value, (bool, np.bool_))


def plot_routes(
    routes: Sequence[Sequence[int]],
    problem: Problem,
    ax: Axes | None = None,
    title: str = "",
    *,
    labels: bool | str = False,
    arrows: bool = True,
    legend: bool | None = None,
) -> Axes:
    """Draw ``routes`` (one per agent) on ``problem``; see :meth:`mrta_opt.Solution.plot`."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    require_problem("Solution.plot", problem)
    if not (_is_flag(labels) or (isinstance(labels, str) and labels in ("agents", "tasks"))):
        raise InvalidOptionError(f"Solution.plot: labels must be a bool, 'agents' or "
                                 f"'tasks', got {labels!r}")  # fmt: skip
    for name, value in (("arrows", arrows), ("legend", legend)):
        if not (_is_flag(value) or (name == "legend" and value is None)):
            accepted = "True, False or None" if name == "legend" else "True or False"
            raise InvalidOptionError(
                f"Solution.plot: {name} must be {accepted}, got {value!r}"
            )
    if not isinstance(title, str):
        raise InvalidOptionError(f"Solution.plot: title must be a str or None, got {title!r}")
    tasks_visited = [t for route in routes for t in route]
    if len(routes) != problem.n_agents or not all(
        0 <= t < problem.n_tasks for t in tasks_visited
    ):
        raise InvalidSolutionError(
            f"Solution.plot: these {len(routes)} routes are not of this problem "
            f"({problem.n_agents} agents, {problem.n_tasks} tasks)"
        )
    if ax is not None and not callable(getattr(ax, "scatter", None)):
        raise InvalidOptionError(
            f"Solution.plot: ax must be matplotlib Axes, got {type(ax).__name__}"
        )
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6))
    tasks, agents = problem.tasks, problem.agents
    both = bool(labels) if _is_flag(labels) else None  # None: only the one named
    show_agents = labels == "agents" if both is None else both
    show_tasks = labels == "tasks" if both is None else both
    if legend is None:
        legend = problem.n_agents <= 12
    handles = []
    if problem.n_tasks:
        ax.scatter(tasks[:, 0], tasks[:, 1], c="0.35", s=18, marker="o", zorder=3)
        handles.append(
            Line2D([], [], ls="", marker="o", color="0.35", markersize=5, label="task")
        )
    for a, route in enumerate(routes):
        color = agent_color(a)
        ax.scatter(*agents[a], color=color, s=80, marker="s", edgecolor="k", zorder=4)
        length = 0.0
        if route:
            pts = np.vstack([agents[a][None, :], tasks[list(route)]])
            length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
            ax.plot(pts[:, 0], pts[:, 1], "-", color=color, lw=1.6, zorder=2)
            if arrows:
                for p0, p1 in pairwise(pts):
                    ax.annotate(
                        "",
                        xy=(float(p1[0]), float(p1[1])),
                        xytext=(float(p0[0]), float(p0[1])),
                        arrowprops={
                            "arrowstyle": "-|>",
                            "color": color,
                            "lw": 1.2,
                            "shrinkA": 4,
                            "shrinkB": 4,
                            "mutation_scale": 11,
                        },
                        zorder=2,
                    )
        if show_agents:
            ax.annotate(
                f"a{a}",
                agents[a],
                textcoords="offset points",
                xytext=(5, 5),
                fontsize=8,
                fontweight="bold",
                color=color,
            )
        handles.append(
            Line2D(
                [],
                [],
                color=color,
                marker="s",
                markeredgecolor="k",
                lw=1.6,
                label=f"agent {a}: {len(route)} tasks, {length:.1f}",
            )
        )
    if show_tasks:
        for j, (x, y) in enumerate(tasks):
            ax.annotate(str(j), (x, y), textcoords="offset points", xytext=(3, -9), fontsize=7)
    if legend and handles:
        ax.legend(handles=handles, loc="best", fontsize=8, framealpha=0.85)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(title)
    return ax


#: tab20 reordered so that neighbouring agents never share a hue: the ten dark
#: shades first, then the ten light ones
_TAB20_ORDER = (0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 1, 3, 5, 7, 9, 11, 13, 15, 17, 19)


def agent_color(a: int) -> tuple[float, float, float, float]:
    """The colour of agent ``a`` in route plots: distinct hues for neighbours.

    Agents 0-9 get tab10's ten hues, 10-19 their light shades; beyond 20
    the hue steps by the golden ratio, so neighbours still differ.
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import hsv_to_rgb

    if a < 20:
        return tuple(plt.get_cmap("tab20")(_TAB20_ORDER[a]))  # type: ignore[return-value]
    h = (a * 0.6180339887498949) % 1.0
    r, g, b = hsv_to_rgb((h, 0.75, 0.85))
    return (float(r), float(g), float(b), 1.0)
