"""The shared checks of a command's numbers: one message format for every flag."""

from __future__ import annotations

import math

import pytest

from fsnet_jax.errors import (
    EXIT_BAD_INPUT,
    EXIT_INTERRUPTED,
    EXIT_OK,
    InputError,
    Terminated,
    check_at_least,
    check_pixels,
    run_reporting_errors,
)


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


@pytest.mark.parametrize("raised, code, message", [
    (Terminated("signal SIGTERM"), EXIT_INTERRUPTED, "prog: interrupted (signal SIGTERM)"),
    (KeyboardInterrupt(), EXIT_INTERRUPTED, "prog: interrupted (SIGINT)"),
    (InputError("--out x: expected a file"), EXIT_BAD_INPUT,
     "prog: error: --out x: expected a file"),
    (FileNotFoundError(2, "No such file or directory", "a.npz"), EXIT_BAD_INPUT,
     "prog: error: a.npz: No such file or directory"),
])
def test_run_reporting_errors_maps_each_stop_to_its_exit_code(capsys, raised, code, message):
    def command():
        raise raised

    assert run_reporting_errors("prog", command) == code
    assert capsys.readouterr().err.strip() == message
    assert run_reporting_errors("prog", lambda: None) == EXIT_OK
