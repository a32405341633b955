"""The shared checks of a command's numbers: one message format for every flag."""

from __future__ import annotations

import math

import pytest

from fsnet_jax.errors import InputError, check_at_least, check_pixels


def test_check_at_least_names_the_flag_and_lets_an_absent_flag_pass():
    check_at_least("--num", 1, 1)
    check_at_least("--limit", None, 0)  # not given
    with pytest.raises(InputError, match=r"^--num: expected >= 1, got 0$"):
        check_at_least("--num", 0, 1)
    with pytest.raises(InputError, match=r"^--limit: expected >= 0, got -3$"):
        check_at_least("--limit", -3, 0)


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf])
def test_check_pixels_refuses_what_is_not_a_positive_finite_length(value):
    with pytest.raises(InputError, match=rf"^--tau-max: expected a positive number of pixels, "
                       rf"got {value}$"):
        check_pixels("--tau-max", value)


def test_check_pixels_accepts_a_positive_length():
    check_pixels("--threshold", 0.25)
