"""A fused CPU kernel for the per-hypothesis part of epipolar attention.

XLA's CPU backend lowers gathers to scalar loops (about 1 ns per gathered float here), and the
value gather alone is Q x 4D x C = 23.6M floats per hypothesis and direction at the official size.
This kernel does, for each query: logits from the score map's bilinear taps, the softmax over the D
samples, and the softmax- and bilinear-weighted sum of value rows, without materialising any
[Q, 4D, C] volume, in parallel over queries. It computes exactly what `epipolar_attention.attend`
computes (the pure-JAX path used on accelerators and for gradients); `tests/test_epipolar_kernel.py`
pins the two together.
"""

from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; keep the module importable
    numba = None


def _kernel(scores, values, idx, w, out):  # pragma: no cover - compiled by numba
    # scores [G, Q, P, H]; values [G, P, C]; idx, w [B, Q, D, 4]; out [B, Q, C]; G in {1, B}.
    nb, nq, nd, _ = idx.shape
    nh = scores.shape[3]
    nc = values.shape[2]
    hd = nc // nh
    shared = scores.shape[0] == 1
    for job in numba.prange(nb * nq):
        b = job // nq
        q = job % nq
        g = 0 if shared else b
        logits = np.zeros((nd, nh), np.float32)
        for d in range(nd):
            for t in range(4):
                wt = w[b, q, d, t]
                if wt != 0.0:
                    p = idx[b, q, d, t]
                    for h in range(nh):
                        logits[d, h] += wt * scores[g, q, p, h]
        for h in range(nh):
            m = logits[0, h]
            for d in range(1, nd):
                m = max(m, logits[d, h])
            s = np.float32(0.0)
            for d in range(nd):
                e = np.exp(logits[d, h] - m)
                logits[d, h] = e
                s += e
            for d in range(nd):
                logits[d, h] /= s
        acc = np.zeros(nc, np.float32)
        for d in range(nd):
            for t in range(4):
                wt = w[b, q, d, t]
                if wt != 0.0:
                    p = idx[b, q, d, t]
                    for h in range(nh):
                        c = logits[d, h] * wt
                        o = h * hd
                        for k in range(hd):
                            acc[o + k] += c * values[g, p, o + k]
        for k in range(nc):
            out[b, q, k] = acc[k]


_compiled = None


def available() -> bool:
    """Whether the kernel can run (numba importable)."""
    return numba is not None


def epipolar_attend_cpu(scores: np.ndarray, values: np.ndarray, idx: np.ndarray, w: np.ndarray
                        ) -> np.ndarray:
    """Host implementation of epipolar attention for a batch of hypotheses.

    Args:
      scores: [..., Q, P, H] float32 score maps (leading dims 1 or equal to idx's).
      values: [..., P, C] float32 projected values (same leading dims as scores).
      idx: [..., Q, D, 4] int32 flat bilinear tap indices into P.
      w: [..., Q, D, 4] float32 bilinear tap weights (zero off the map).
    Returns:
      [..., Q, C] float32 attention messages (heads concatenated).
    """
    global _compiled
    if _compiled is None:
        _compiled = numba.njit(parallel=True, fastmath=False, cache=True, nogil=True)(_kernel)
    lead = idx.shape[:-3]
    q, p_, h = scores.shape[-3:]
    c = values.shape[-1]
    nb = int(np.prod(lead)) if lead else 1
    groups = int(np.prod(scores.shape[:-3])) if scores.ndim > 3 else 1
    if groups not in (1, nb):
        raise ValueError(f"score maps with leading shape {scores.shape[:-3]} do not match "
                         f"tap indices with leading shape {lead}")
    s = np.ascontiguousarray(scores, np.float32).reshape(groups, q, p_, h)
    v = np.ascontiguousarray(values, np.float32).reshape(groups, p_, c)
    i = np.ascontiguousarray(idx, np.int32).reshape(nb, *idx.shape[-3:])
    ww = np.ascontiguousarray(w, np.float32).reshape(nb, *w.shape[-3:])
    out = np.empty((nb, q, c), np.float32)
    _compiled(s, v, i, ww, out)
    return out.reshape(*lead, q, c)
