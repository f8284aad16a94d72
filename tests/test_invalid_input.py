"""Every bad option, bid, coordinate or graph gives a named error.

One fuzz test covers the option space of every method (each bad value must
raise ``InvalidOptionError`` naming the option); the other tests cover the
input classes found by the adversarial run: broken bids, coordinates whose
distances overflow, non-numeric coordinates, coincident agents on a
geometric graph, and CBBA's independence of the units.
"""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

import mrta_opt
from mrta_opt import (
    Dataset,
    InvalidBidError,
    InvalidOptionError,
    InvalidProblemError,
    Problem,
    Status,
    solve,
    worlds,
)
from mrta_opt.algorithms import get_method
from mrta_opt.bidders import BaseBidder, Bids
from mrta_opt.cli import main
from mrta_opt.compare import compare, reference_costs, summary_table
from mrta_opt.consensus import CbbaEngine
from mrta_opt.consensus.graphs import _min_connecting_range
from mrta_opt.problem import MAX_COORDINATE, MIN_EXTENT


# -- bids ----------------------------------------------------------------------------
class _BrokenBidder(BaseBidder):
    """Warped marginal bids with one bad value on task ``task`` for agent ``agent``."""

    name = "broken"

    def __init__(self, bad, task: int = 0, agent: int = 0, where: str = "values") -> None:
        self.bad, self.task, self.agent, self.where = bad, task, agent, where

    def bid(self, view):
        score = 2 * view.scale + 1 - view.delta
        good = np.minimum(score, view.last_bid[:, None])
        out = np.array(good, dtype=np.result_type(good, np.asarray(self.bad)))
        rows = view.agents == self.agent
        free = ~view.in_bundle[:, self.task]
        out[rows & free, self.task] = self.bad
        if self.where == "priority":
            out[~np.isnan(out)] = score[~np.isnan(out)]
            return Bids(good, priority=out)
        return out


@given(
    bad=st.sampled_from([np.nan, -np.inf, 1 + 2j, "x"]),
    seed=st.integers(0, 10_000),
    data=st.data(),
)
def test_broken_bids_raise_naming_the_bidder(bad, seed, data):
    rng = np.random.default_rng(seed)
    p = worlds.random_problem(int(rng.integers(1, 5)), int(rng.integers(1, 9)), seed=seed)
    task = data.draw(st.integers(0, p.n_tasks - 1))
    agent = data.draw(st.integers(0, p.n_agents - 1))
    graph = data.draw(st.sampled_from(["complete", "line"]))
    with pytest.raises(InvalidBidError, match="'broken'"):
        solve(p, "cbba", bidder=_BrokenBidder(bad, task, agent), graph=graph)


@pytest.mark.parametrize("bad", [np.nan])
def test_nan_priority_raises(bad):
    p = worlds.random_problem(3, 6, seed=1)
    with pytest.raises(InvalidBidError, match="NaN priority"):
        solve(p, "cbba", bidder=_BrokenBidder(bad, 2, 1, where="priority"))


@pytest.mark.parametrize("bad", [np.nan, -np.inf])
def test_broken_fixed_bids_raise(bad):
    p = worlds.random_problem(3, 4, seed=1)
    bids = np.ones((3, 4))
    bids[1, 2] = bad
    engine = CbbaEngine().reset(p)
    with pytest.raises(InvalidBidError, match="CbbaEngine.step"):
        engine.step(bids=bids)
    with pytest.raises(InvalidBidError, match="dtype"):
        engine.step(bids=bids.astype(complex))


def test_plus_inf_and_minus_inf_in_the_bundle_stay_legal():
    # +inf is a claim; -inf on a task already in the agent's bundle is never used.
    p = worlds.random_problem(3, 6, seed=2)
    s = solve(p, "cbba", bidder=_BrokenBidder(np.inf, 0, 1), improve="none")
    assert s.status == Status.FEASIBLE and 0 in s.routes[1]


# -- CBBA does not depend on the units ----------------------------------------------
@given(
    seed=st.integers(0, 10_000),
    exponent=st.integers(-9, 9),
    bidder=st.sampled_from(["warped", "path_time", "time_discounted", "marginal"]),
    graph=st.sampled_from(["complete", "line", "geometric"]),
    capacity=st.sampled_from(["loose", "tight"]),
)
def test_cbba_routes_do_not_depend_on_the_units(seed, exponent, bidder, graph, capacity):
    # The tie tolerance was absolute (1e-9) and the distance bidders' constant had an
    # absolute +1, so the same world in metres and in kilometres ran different auctions.
    rng = np.random.default_rng(seed)
    b = worlds.random_problem(
        int(rng.integers(1, 7)), int(rng.integers(0, 20)), seed=seed, capacity=capacity
    )
    f = 10.0**exponent
    p = Problem(b.agents * f, b.tasks * f, capacity=b.capacity)
    opts = {"bidder": bidder, "graph": graph, "max_iterations": 30}
    ref, got = solve(b, "cbba", **opts), solve(p, "cbba", **opts)
    assert got.routes == ref.routes
    assert got.status == ref.status and got.iterations == ref.iterations


# -- one fuzz test over the option space of every method -----------------------------
NAN, INF = float("nan"), float("inf")
JUNK = st.one_of(
    st.text(max_size=3),
    st.binary(max_size=2),
    st.complex_numbers(allow_nan=False, allow_infinity=False, min_magnitude=1),
    st.lists(st.integers(), max_size=2),
    st.dictionaries(st.text(max_size=1), st.integers(), max_size=1),
)
NOT_NUMBER = st.one_of(JUNK, st.booleans(), st.just(NAN))
NOT_INT = st.one_of(NOT_NUMBER, st.floats(allow_nan=False).filter(lambda x: x != 0), st.just(1.0))


def _below(low):
    return (
        st.floats(max_value=low, exclude_max=True, allow_nan=False)
        | st.integers(max_value=int(np.ceil(low)) - 1)
        | st.integers(max_value=-(2**63) - 1)  # below int64: numpy cannot hold it
    )


BAD_OPTIONS: dict[str, dict[str, st.SearchStrategy]] = {
    "cbba": {
        "drop_prob": NOT_NUMBER | st.none() | _below(0) | st.floats(min_value=1.0) | st.just("0.5"),
        "seed": NOT_INT | st.integers(max_value=-1),
        "max_iterations": NOT_INT | st.none() | st.integers(max_value=0),
        "patience": NOT_INT | st.integers(max_value=0),
        "tie_eps": NOT_NUMBER | st.none() | _below(0) | st.just(INF),
        "comm_range": NOT_NUMBER | _below(0) | st.just(INF),
        "release_reset": st.text(max_size=4) | st.none() | st.integers() | st.booleans(),
        "bidder_options": st.one_of(st.integers(), st.text(max_size=2), st.lists(st.integers())),
        "bidder": st.integers() | st.text(min_size=1, max_size=3) | st.none().map(lambda _: 4.5),
        "graph": st.sampled_from(["nope", 5, "x"])
        | st.just(np.full((3, 3), "1"))
        | st.just(np.full((3, 3), NAN))
        | st.just(np.full((3, 3), 2.0))
        | st.just(np.ones((2, 2))),
    },
    "pyvrp": {
        "time_limit": NOT_NUMBER | st.none() | _below(0) | st.just(INF) | st.just(0.0),
        "seed": NOT_INT | st.integers(max_value=-1) | st.just(2**32),
        "certify": st.integers() | st.text(max_size=2) | st.none(),
        "scale": NOT_NUMBER | _below(1e-300) | st.just(INF) | st.just(0) | st.just(1e-12),
    },
    "milp": {
        "threads": NOT_INT | st.integers(max_value=0),
        "time_limit": NOT_NUMBER | st.just(INF) | _below(0) | st.just(0.0) | st.just(-0.0),
        "mip_gap": NOT_NUMBER | st.none() | _below(0) | st.floats(min_value=1.0),
        "formulation": st.text(max_size=4) | st.integers() | st.none(),
        "backend": st.text(max_size=4) | st.lists(st.text(max_size=2), max_size=1) | st.none(),
        "max_columns": NOT_INT | st.integers(max_value=0),
    },
}
# values some generated strategies can hit that are legal after all
LEGAL = {
    ("cbba", "bidder"): {"warped", "marginal", "path_time"},
    ("milp", "formulation"): {"auto", "dfj", "flow", "mtz", "load", "sp"},
}


@st.composite
def _bad_option(draw):
    method = draw(st.sampled_from(sorted(mrta_opt.methods())))
    table = BAD_OPTIONS.get(method, {})
    if not table or draw(st.integers(0, 9)) == 0:  # an option the method does not take
        name = draw(st.sampled_from(["tim_limit", "seeed", "x", "threads_"]))
        assume(name not in get_method(method).options)
        return method, name, 1
    name = draw(st.sampled_from(sorted(table)))
    value = draw(table[name])
    assume(not (isinstance(value, str) and value in LEGAL.get((method, name), ())))
    return method, name, value


@given(case=_bad_option(), seed=st.integers(0, 100))
def test_every_bad_option_raises_invalid_option_error_naming_it(case, seed):
    method, name, value = case
    p = worlds.random_problem(3, 5, seed=seed, capacity="tight")
    opts = {name: value}
    if method == "cbba" and name == "comm_range":
        opts["graph"] = "geometric"
    if method == "pyvrp":
        pytest.importorskip("pyvrp")
        opts.setdefault("time_limit", 0.2) if name != "time_limit" else None
    with pytest.raises(InvalidOptionError, match=name if name != "bidder" else "bidder"):
        solve(p, method, **opts)


# -- coordinates -------------------------------------------------------------------
@given(
    big=st.floats(min_value=MAX_COORDINATE, exclude_min=True, allow_infinity=False),
    sign=st.sampled_from([1.0, -1.0]),
    in_agents=st.booleans(),
    col=st.integers(0, 1),
)
def test_coordinates_whose_distances_could_overflow_are_refused(big, sign, in_agents, col):
    agents, tasks = np.zeros((2, 2)), np.ones((3, 2))
    (agents if in_agents else tasks)[1, col] = sign * big
    with pytest.raises(InvalidProblemError, match="1e\\+150"):
        Problem(agents, tasks)


@given(
    st.floats(min_value=-MAX_COORDINATE, max_value=MAX_COORDINATE),
    st.floats(min_value=-MAX_COORDINATE, max_value=MAX_COORDINATE),
)
def test_accepted_coordinates_give_finite_distances_and_costs(x, y):
    agents, tasks = [[x, y], [-x, -y]], [[y, x], [-y, x], [x, -y]]
    points = np.array([*agents, *tasks])
    extent = float(np.max(points.max(axis=0) - points.min(axis=0)))
    if 0 < extent < MIN_EXTENT:  # squared distances would underflow: refused, not costed at 0
        with pytest.raises(InvalidProblemError, match="distances would round to 0"):
            Problem(agents, tasks)
        return
    p = Problem(agents, tasks)
    assert np.isfinite(p.agent_task_dist).all() and np.isfinite(p.task_task_dist).all()
    assert (max(p.agent_task_dist.max(), p.task_task_dist.max()) > 0) == (extent > 0)
    s = solve(p, "greedy")
    assert np.isfinite(s.cost)


@given(
    bad=st.one_of(
        st.text(min_size=1, max_size=3),
        st.binary(min_size=1, max_size=2),
        st.booleans(),
        st.complex_numbers(allow_nan=False, allow_infinity=False),
        st.none(),
    ),
    in_agents=st.booleans(),
)
def test_non_real_coordinates_are_rejected_not_converted(bad, in_agents):
    rows = [[0, 0], [1, bad]]
    with pytest.raises(InvalidProblemError, match="real numbers|numbers"):
        Problem(rows, [[2, 2]]) if in_agents else Problem([[0, 0]], rows)


@pytest.mark.parametrize("shape", [(0, 3), (3, 0), (0, 1), (0, 0, 2)])
def test_empty_task_arrays_of_the_wrong_shape_are_rejected(shape):
    with pytest.raises(InvalidProblemError, match="shape"):
        Problem([[0, 0]], np.zeros(shape))


@pytest.mark.parametrize("side", [1e200, MAX_COORDINATE * 2, -1.0, 0.0, NAN, INF, True, "5"])
def test_generate_side_is_checked(side, tmp_path):
    with pytest.raises(InvalidProblemError, match="side"):
        worlds.random_problem(2, 3, side=side)
    if isinstance(side, float):
        assert main(["generate", "-o", str(tmp_path / "w.json"), "--agents", "2",
                     "--tasks", "3", "--side", str(side)]) == 2  # fmt: skip


# -- geometric graph with coincident agents ------------------------------------------
@given(seed=st.integers(0, 10_000), n=st.integers(1, 7), dup=st.integers(1, 7), data=st.data())
def test_geometric_graph_with_coincident_agents(seed, n, dup, data):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 10, (n, 2))
    agents = pts[rng.integers(0, n, n + dup)]  # repeats, possibly all the same point
    p = Problem(agents, rng.uniform(0, 10, (4, 2)))
    s = solve(p, "cbba", graph="geometric")
    assert s.status == Status.FEASIBLE
    d = np.linalg.norm(agents[:, None] - agents[None], axis=2)
    r = _min_connecting_range(agents)
    g = nx.from_numpy_array((d <= r).astype(int))
    assert nx.is_connected(g)  # the smallest radius that connects...
    if r > 0 and len(agents) > 1:
        below = nx.from_numpy_array((d < r).astype(int))
        assert not nx.is_connected(below)  # ...and no smaller one does


# -- the CLI ------------------------------------------------------------------------
@pytest.mark.parametrize(
    "argv, message",
    [
        (["compare", "-q", "-O", "milpp.time_limit=5"], "unknown method"),
        (["compare", "-q", "--methods", "greedy", "-O", "milp.time_limit=5"], "not in this run"),
        (["compare", "-q", "--methods", "greedy", "-O", "greedy.seed=1"], "does not take"),
        (["compare", "-q", "--methods", "cbba", "-O", "cbba.tim_limit=1"], "does not take"),
        (["compare", "-q", "--methods", ","], "names no method"),
        (["compare", "-q", "--methods", " , ,"], "names no method"),
        (["compare", "-q", "--methods", "greedy,greedy"], "twice"),
        (["compare", "-q", "-j", "0"], "--jobs"),
        (["compare", "-q", "--methods", "cbba", "-O", 'cbba.drop_prob="0.5"'], "drop_prob"),
        (["generate", "-o", "W", "--agents", "2", "--tasks", "3", "--worlds", "-1"], "--worlds"),
        (["generate", "-o", "W", "--agents", "0", "--tasks", "3"], "--agents"),
        (["generate", "-o", "W", "--agents", "2", "--tasks", "3", "--seed", "-1"], "--seed"),
    ],
)
def test_cli_rejects_bad_flags_with_a_message(argv, message, tmp_path, capsys):
    argv = [str(tmp_path / "w.json") if a == "W" else a for a in argv]
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_compare_eta_never_exceeds_100_and_a_proven_optimum_is_not_ranked_below(tmp_path):
    # A stored "optimum" far below what a proven milp optimum finds: the reference is the
    # lowest known cost, and only a proven optimum that attains it makes it "optimal".
    problems = [worlds.random_problem(2, 5, seed=k) for k in range(3)]
    ds = Dataset(name="d", problems=problems, optimal_costs=[None, None, None])
    sols, _ = compare(ds, ["greedy", "bruteforce"], progress=False)
    refs, kinds = reference_costs(ds, sols)
    assert kinds == ["optimal"] * 3
    assert refs == pytest.approx([s.cost for s in sols["bruteforce"]])
    rows, _, _ = summary_table(ds, sols)
    for row in rows:
        assert row[2] <= 100.0 and row[3] <= 100.0
