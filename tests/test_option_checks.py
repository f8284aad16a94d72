"""The shared option checks accept every real number and refuse the rest by name."""

from __future__ import annotations

import math
from decimal import Decimal
from fractions import Fraction

import numpy as np
import pytest

import mrta_opt
from mrta_opt import InvalidOptionError
from mrta_opt.registry import check_int, check_number


class _FloatRaises(float):
    def __float__(self) -> float:
        raise RuntimeError("no float for you")


class _ReprRaises:
    def __repr__(self) -> str:
        raise RuntimeError("no repr either")


NUMPY_REALS = [
    t(3)
    for t in (
        np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64,
        np.float16, np.float32, np.float64, np.longdouble,
    )
]  # fmt: skip


@pytest.mark.parametrize("value", [3, 3.0, Fraction(3), Decimal("3"), *NUMPY_REALS])
def test_every_real_number_type_is_accepted_as_a_number(value: object) -> None:
    assert check_number("m", "x", value, low=0) == 3.0


@pytest.mark.parametrize(
    "value",
    [
        -(2**63) - 1,  # below int64
        -(10**400),  # beyond the float range
        10**400,
        Decimal("NaN"),
        Decimal("1e400"),
        Decimal("-1"),
        Fraction(-1, 3),
        np.complex128(1),
        _FloatRaises(1.0),
        _ReprRaises(),
        True,
        np.bool_(False),
        "1",
        float("nan"),
        math.inf,
    ],
)
def test_values_outside_a_finite_range_or_not_real_raise_naming_the_option(value: object) -> None:
    with pytest.raises(InvalidOptionError, match="option x=.*accepted: a finite number >= 0"):
        check_number("m", "x", value, low=0)


def test_huge_ints_are_kept_exact_and_compared_exactly() -> None:
    big = 10**400
    assert check_int("m", "n", big, minimum=1) == big
    assert check_int("m", "n", np.uint64(2**64 - 1), minimum=0) == 2**64 - 1
    with pytest.raises(InvalidOptionError, match="option n=-1000.*integer >= 1"):
        check_int("m", "n", -(10**400), minimum=1)


@pytest.mark.parametrize("value", [2.0, Fraction(2), Decimal(2), True, np.float64(2), "2"])
def test_non_integers_are_refused_as_ints(value: object) -> None:
    with pytest.raises(InvalidOptionError, match="option n="):
        check_int("m", "n", value, minimum=1)


def test_long_values_are_shortened_in_the_message() -> None:
    with pytest.raises(InvalidOptionError) as info:
        check_number("m", "x", -(10**400), low=0)
    assert len(str(info.value)) < 160


@pytest.mark.parametrize("value", [-(2**63) - 1, 10**400, Decimal("NaN"), _FloatRaises(1.0)])
def test_solve_names_the_option_for_extreme_values(value: object) -> None:
    p = mrta_opt.worlds.random_problem(3, 5, seed=0)
    with pytest.raises(InvalidOptionError, match="comm_range"):
        mrta_opt.solve(p, "cbba", graph="geometric", comm_range=value)
