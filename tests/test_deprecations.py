"""Old spellings (method names, the views' a/b names) still work, with a warning naming the new."""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import pytest

from fsnet_jax.deprecations import (
    add_renamed_argument,
    canonical_method,
    choice_with_renames,
    renamed_keywords,
)
from fsnet_jax.evaluation.methods import check_methods


def test_renamed_methods_map_to_one_name_with_a_warning():
    with pytest.warns(DeprecationWarning, match="fsnet_candidate_filter"):
        assert canonical_method("fsnet_candidates") == "fsnet_candidate_filter"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert canonical_method("magsac") == "magsac"
    with pytest.warns(DeprecationWarning, match="estimator_fsnet_candidate_filter"):
        assert check_methods(["magsac", "estimator_fsnet_candidates"]) == (
            "magsac", "estimator_fsnet_candidate_filter")


def test_the_estimator_accepts_the_old_method_name():
    from fsnet_jax.errors import InputError
    from fsnet_jax.estimation import estimate_fundamental

    x = np.random.default_rng(0).uniform(0, 100, (20, 2))
    # The old name reaches the new one's own check (it needs a scorer), after the warning.
    with pytest.warns(DeprecationWarning), pytest.raises(InputError,
                                                         match="fsnet_candidate_filter"):
        estimate_fundamental(x, x, method="fsnet_candidates")


def test_renamed_keywords():
    @renamed_keywords(image_a="image0")
    def f(image0, image1=None):
        return image0, image1

    with pytest.warns(DeprecationWarning, match="'image_a' is deprecated; use 'image0'"):
        assert f(image_a=1, image1=2) == (1, 2)
    with pytest.raises(TypeError, match="both"):
        f(image_a=1, image0=1)


def test_scorer_accepts_the_old_keywords():
    from fsnet_jax.scoring import FSNetScorer

    K = np.array([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]])
    E = np.eye(3)[None]
    with pytest.warns(DeprecationWarning, match=r"use 'K[01]'"):
        old = FSNetScorer.essential_to_fundamental(E, K_a=K, K_b=K)
    np.testing.assert_array_equal(old, FSNetScorer.essential_to_fundamental(E, K0=K, K1=K))


def test_renamed_flags_and_choices(capsys):
    p = argparse.ArgumentParser(prog="cmd")
    add_renamed_argument(p, "--image0", "--image-a", required=True, help="image 0")
    add_renamed_argument(p, "--T-0to1", "--T-ab", dest="T_0to1")
    p.add_argument("--method", type=choice_with_renames(("magsac", "fsnet_candidate_filter"),
                                                        "--method"))
    args = p.parse_args(["--image0", "x.png"])
    assert args.image0 == "x.png" and capsys.readouterr().err == ""
    args = p.parse_args(["--image-a", "y.png", "--T-ab", "T.txt", "--method", "fsnet_candidates"])
    assert (args.image0, args.T_0to1, args.method) == ("y.png", "T.txt", "fsnet_candidate_filter")
    err = capsys.readouterr().err
    assert "--image-a is deprecated; use --image0" in err and "--T-ab is deprecated" in err
    assert "--method fsnet_candidates is deprecated" in err
    with pytest.raises(SystemExit):
        p.parse_args(["--image0", "x", "--method", "nope"])
    assert "invalid choice: 'nope'" in capsys.readouterr().err
    assert "formerly --image-a" in p.format_help()
