"""The solver-neutral model: shapes, warm-start vectors, decoding, cut rows."""

import numpy as np
import pytest

from mrta_opt import Problem
from mrta_opt.errors import InvalidOptionError, InvalidSolutionError
from mrta_opt.formulation import (
    FORMULATIONS,
    build_model,
    cut_rows,
    decode,
    integer_cut_sets,
    separate_fractional,
    set_violation,
)
from mrta_opt.heuristics import sequential_greedy
from mrta_opt.worlds import random_problem


@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.parametrize("capacity", ["loose", "tight", 1])
def test_routes_encode_to_feasible_point(formulation, capacity):
    p = random_problem(7 if capacity == 1 else 3, 7, seed=4, capacity=capacity)
    m = build_model(p, formulation)
    routes = sequential_greedy(p)
    v = m.values_from_routes(routes)
    Av = m.A @ v
    assert (Av >= m.row_lo - 1e-9).all() and (Av <= m.row_hi + 1e-9).all()
    assert (v >= m.col_lo - 1e-9).all() and (v <= m.col_hi + 1e-9).all()
    assert m.objective(v) == pytest.approx(p.total_cost(routes))
    assert decode(m, v).routes == routes
    assert len(m.row_names()) == m.n_rows and len(m.column_names()) == m.n_cols


def test_decode_finds_subtours_and_long_routes():
    p = Problem([[0, 0]], [[1, 0], [2, 0], [3, 0], [9, 9], [9, 8]], capacity=None)
    m = build_model(p, "dfj")
    v = np.zeros(m.n_cols)
    v[m.x_col[0, 0]] = v[m.y_col[0, 1]] = v[m.y_col[1, 2]] = 1
    v[m.y_col[3, 4]] = v[m.y_col[4, 3]] = 1  # a 2-cycle not reached by the agent
    dec = decode(m, v)
    assert dec.routes == ((0, 1, 2),) and dec.cycles == ((3, 4),) and not dec.feasible
    sets = integer_cut_sets(dec, p.max_route_length)
    rows, lo, hi = cut_rows(m, sets)
    assert (rows @ v > hi + 1e-9).any() or (rows @ v < lo - 1e-9).any()


def test_decode_rejects_fractional_and_broken_points():
    p = random_problem(2, 4, seed=1)
    m = build_model(p, "dfj")
    v = np.full(m.n_cols, 0.5)
    with pytest.raises(InvalidSolutionError, match="not integral"):
        decode(m, v)
    with pytest.raises(InvalidSolutionError, match="in-degree"):
        decode(m, np.zeros(m.n_cols))


def test_capacity_cut_is_valid_and_cuts_long_route():
    p = Problem([[0, 0], [10, 10]], [[1, 0], [2, 0], [3, 0], [4, 0]], capacity=2)
    m = build_model(p, "dfj")
    v = np.zeros(m.n_cols)
    v[m.x_col[0, 0]] = v[m.y_col[0, 1]] = v[m.y_col[1, 2]] = v[m.y_col[2, 3]] = 1
    dec = decode(m, v)
    assert dec.long_routes == (0,)
    rows, lo, hi = cut_rows(m, integer_cut_sets(dec, 2))
    assert ((rows @ v > hi + 1e-9) | (rows @ v < lo - 1e-9)).any()
    # every feasible allocation satisfies them
    good = m.values_from_routes(((0, 1), (3, 2)))
    assert ((rows @ good <= hi + 1e-9) & (rows @ good >= lo - 1e-9)).all()


def test_fractional_separation_finds_a_fractional_subtour():
    p = Problem([[0, 0]], [[1, 0], [2, 0], [8, 8], [8, 9], [9, 9]], capacity=None)
    m = build_model(p, "dfj")
    v = np.zeros(m.n_cols)
    v[m.x_col[0, 0]] = v[m.y_col[0, 1]] = 1
    for i, j in ((2, 3), (3, 4), (4, 2)):
        v[m.y_col[i, j]] = 1.0
    sets = separate_fractional(m, v)
    assert (2, 3, 4) in sets
    assert set_violation(*_xy(m, v)[1:], (2, 3, 4), p.max_route_length) > 0


def _xy(m, v):
    from mrta_opt.formulation import arc_values

    X, Y = arc_values(m, v)
    return X, Y


def test_unknown_formulation_names_the_available_ones():
    with pytest.raises(InvalidOptionError, match="dfj, flow, mtz"):
        build_model(random_problem(1, 2, seed=0), "tsp")


def test_pruned_model_has_fewer_columns():
    p = random_problem(2, 5, seed=0)
    arcs = np.ones((5, 5), dtype=bool)
    arcs[0, 1] = False
    m = build_model(p, "dfj", arcs=arcs)
    assert m.y_col[0, 1] == -1 and m.n_cols == build_model(p, "dfj").n_cols - 1
    with pytest.raises(ValueError, match="pruned|does not have"):
        m.values_from_routes(((0, 1, 2, 3, 4), ()))
