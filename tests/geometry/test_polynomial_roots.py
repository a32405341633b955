"""Real roots of polynomials (`geometry.polynomial_roots`), the minimal solvers' last step."""

import numpy as np
import pytest

from fsnet_jax.geometry.polynomial_roots import real_roots


@pytest.mark.parametrize("roots", [
    [0.341214314, -127.966166],  # spread as in 5-point polynomials: Newton alone stalls
    [-3.0, -1.0, 0.5, 2.0, 7.0, 1e3],
    [1.0, 1.0 + 1e-6],  # close, not multiple
])
def testreal_roots_finds_every_real_root(roots):
    # (z - r) for every root, times an irreducible quadratic (complex pair) to keep it honest.
    coeffs = np.polynomial.polynomial.polyfromroots(roots)
    coeffs = np.polynomial.polynomial.polymul(coeffs, [2.0, 0.3, 1.0]) * 4.4e-3
    out = np.empty(len(coeffs) - 1)
    n = real_roots(np.asarray(coeffs, np.float64), out)
    assert n == len(roots)
    np.testing.assert_allclose(np.sort(out[:n]), np.sort(roots), rtol=1e-9)


def testreal_roots_of_polynomials_withoutreal_roots_or_degree():
    out = np.empty(4)
    assert real_roots(np.array([1.0, 0.0, 1.0]), out) == 0  # 1 + z^2
    assert real_roots(np.array([3.0, 0.0, 0.0]), out) == 0  # a constant
    assert real_roots(np.array([2.0, -1.0, 0.0, 0.0]), out) == 1 and out[0] == pytest.approx(2.0)

