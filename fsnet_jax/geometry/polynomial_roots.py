"""Real roots of univariate polynomials in compiled code (numba): Sturm sequences and Newton.

For the minimal solvers (`geometry.minimal_solvers`): the degree-10 polynomial of the 5-point
algorithm and the cubic of the 7-point one, where a general eigen-solver (a companion matrix and
LAPACK) would cost far more than the rest of a sample's solution. Coefficients low degree first.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def poly_eval(c, deg, x):  # pragma: no cover - compiled
    """c[0] + c[1] x + ... + c[deg] x^deg (Horner)."""
    out = c[deg]
    for k in range(deg - 1, -1, -1):
        out = out * x + c[k]
    return out


@numba.njit(cache=True, nogil=True)
def _sign_changes(seq, degs, count, x):  # pragma: no cover - compiled
    changes = 0
    last = 0.0
    for k in range(count):
        v = poly_eval(seq[k], degs[k], x)
        if v != 0.0:
            if last != 0.0 and (v > 0.0) != (last > 0.0):
                changes += 1
            last = v
    return changes


@numba.njit(cache=True, nogil=True)
def _polish_root(p, deg, lo, hi):  # pragma: no cover - compiled
    """The one root of p in (lo, hi]: Newton steps inside a shrinking sign bracket, bisection
    whenever a step leaves the bracket or fails to halve the previous one (far from the root a
    degree-10 Newton step shrinks x by only ~1/10)."""
    f_lo = poly_eval(p, deg, lo)
    f_hi = poly_eval(p, deg, hi)
    if f_lo == 0.0:
        return lo
    if f_hi == 0.0:
        return hi
    bracket = (f_lo > 0.0) != (f_hi > 0.0)
    x = 0.5 * (lo + hi)
    step_old = hi - lo
    for _ in range(200):
        f = 0.0
        df = 0.0
        for k in range(deg, -1, -1):  # p and p' together (Horner)
            df = df * x + f
            f = f * x + p[k]
        if f == 0.0:
            return x
        if bracket:
            if (f > 0.0) == (f_lo > 0.0):
                lo, f_lo = x, f
            else:
                hi = x
        step = f / df if df != 0.0 else np.inf
        x_new = x - step
        if not (lo < x_new < hi) or abs(step) > 0.5 * abs(step_old):
            x_new = 0.5 * (lo + hi)
        step_old = x_new - x
        if abs(step_old) <= 1e-15 * (1.0 + abs(x)):
            return x_new
        x = x_new
    return x


@numba.njit(cache=True, nogil=True)
def real_roots(coeffs, roots):  # pragma: no cover - compiled
    """Distinct real roots of sum_k coeffs[k] z^k (Sturm sequence bracketing, Newton polish).

    Writes them into roots and returns their number. Leading coefficients below 1e-14 of the
    largest lower the degree (a root at infinity is no solution here).
    """
    deg = len(coeffs) - 1
    scale = 0.0
    for k in range(deg + 1):
        scale = max(scale, abs(coeffs[k]))
    if not np.isfinite(scale) or scale == 0.0:
        return 0
    while deg > 0 and abs(coeffs[deg]) <= 1e-14 * scale:
        deg -= 1
    if deg == 0:
        return 0
    n = deg + 1
    seq = np.zeros((n, n))
    degs = np.zeros(n, np.int64)
    for k in range(deg + 1):
        seq[0, k] = coeffs[k] / coeffs[deg]
    degs[0] = deg
    for k in range(1, deg + 1):
        seq[1, k - 1] = k * seq[0, k] / deg
    degs[1] = deg - 1
    count = 2
    while degs[count - 1] > 0:
        # seq[count] = -rem(seq[count - 2], seq[count - 1])
        a = np.empty(n)
        for k in range(n):
            a[k] = seq[count - 2, k]
        da, db = degs[count - 2], degs[count - 1]
        b = seq[count - 1]
        lead = b[db]
        for s in range(da - db, -1, -1):
            q = a[s + db] / lead
            for k in range(db + 1):
                a[s + k] -= q * b[k]
            a[s + db] = 0.0
        dr = db - 1
        mag = 0.0
        for k in range(db):
            mag = max(mag, abs(a[k]))
        while dr >= 0 and abs(a[dr]) <= 1e-14 * mag:
            dr -= 1
        if dr < 0 or mag == 0.0:
            break  # p and p' share a factor (a multiple root): the chain ends here
        for k in range(dr + 1):
            seq[count, k] = -a[k]
        degs[count] = dr
        count += 1
    # Fujiwara's bound on the roots of the monic polynomial (much tighter than Cauchy's here:
    # the coefficients span many orders of magnitude, and every level of bisection costs).
    bound = 0.0
    for k in range(1, deg + 1):
        a = abs(seq[0, deg - k])
        if k == deg:
            a *= 0.5
        bound = max(bound, a ** (1.0 / k))
    bound = 2.0 * bound * (1.0 + 1e-12) + 1e-300
    stack_lo = np.empty(64)
    stack_hi = np.empty(64)
    stack_vlo = np.empty(64, np.int64)
    stack_vhi = np.empty(64, np.int64)
    top = 0
    stack_lo[0], stack_hi[0] = -bound, bound
    stack_vlo[0] = _sign_changes(seq, degs, count, -bound)
    stack_vhi[0] = _sign_changes(seq, degs, count, bound)
    top = 1
    found = 0
    while top > 0:
        top -= 1
        lo, hi = stack_lo[top], stack_hi[top]
        v_lo, v_hi = stack_vlo[top], stack_vhi[top]
        inside = v_lo - v_hi
        if inside <= 0:
            continue
        if inside == 1 or hi - lo <= 1e-12 * (1.0 + abs(lo) + abs(hi)) or top >= 62:
            if found < len(roots):
                roots[found] = _polish_root(seq[0], deg, lo, hi)
                found += 1
            continue
        mid = 0.5 * (lo + hi)
        v_mid = _sign_changes(seq, degs, count, mid)
        stack_lo[top], stack_hi[top], stack_vlo[top], stack_vhi[top] = lo, mid, v_lo, v_mid
        top += 1
        stack_lo[top], stack_hi[top], stack_vlo[top], stack_vhi[top] = mid, hi, v_mid, v_hi
        top += 1
    return found
