"""The estimator's results on a fixed set of inputs are those recorded before its refactors
(tests/estimation/estimator_reference_cases.py): same seed, same samples, same models."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from estimator_reference_cases import FIELDS, REFERENCE, cases, run

CASES = cases()


@pytest.fixture(scope="module")
def reference():
    return dict(np.load(REFERENCE))


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_results_match_the_recorded_reference(case, reference):
    name, kind, args, kwargs = case
    res = run(kind, args, kwargs)
    for f in FIELDS:
        want = reference[f"{name}/{f}"]
        got = getattr(res, f)
        got = np.asarray(np.nan if got is None else got)
        if want.dtype == bool or np.issubdtype(want.dtype, np.integer):
            np.testing.assert_array_equal(got, want, err_msg=f"{name}: {f}")
        else:
            # The same arithmetic in the same order: equal to rounding (1e-9 leaves room for a
            # summation order changed by a refactor, far below any pose difference).
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12, err_msg=f"{name}: {f}")


@pytest.mark.parametrize("case", [c for c in CASES if c[0] in ("F_100_20_tau", "E_100_50_plain")],
                         ids=lambda c: c[0])
def test_flat_option_keywords_still_work_with_a_deprecation_warning(case, reference):
    name, kind, args, kwargs = case
    with pytest.warns(DeprecationWarning, match="RansacOptions") as record:
        res = run(kind, args, kwargs, flat=True)
    assert record[0].filename == __file__ or "estimator_reference_cases" in record[0].filename
    np.testing.assert_array_equal(res.inlier_mask, reference[f"{name}/inlier_mask"])
    np.testing.assert_allclose(res.F, reference[f"{name}/F"], rtol=1e-9, atol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        run(kind, args, kwargs)  # the structs: no warning


def test_deprecation_warnings_point_at_the_callers_line():
    from fsnet_jax.estimation import estimate_fundamental

    x = np.random.default_rng(0).uniform(0, 100, (20, 2))
    with pytest.warns(DeprecationWarning) as record:
        estimate_fundamental(x, x + 1.0, max_iterations=60)
    with pytest.warns(DeprecationWarning) as renamed:
        try:
            estimate_fundamental(x, x, method="fsnet_candidates")
        except Exception:  # the old name reaches the new one's check (it needs a scorer)
            pass
    assert {w.filename for w in record.list + renamed.list} == {__file__}
