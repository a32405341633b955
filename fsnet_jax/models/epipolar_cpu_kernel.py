"""A fused CPU kernel for the per-hypothesis part of epipolar attention.

XLA's CPU backend lowers gathers to scalar loops (about 1 ns per gathered float here), and the
value gather alone is Q x 4D x C = 23.6M floats per hypothesis and direction at the official size.
This kernel does, for each query: logits from the score map's bilinear taps, the softmax over the D
samples, and the softmax- and bilinear-weighted sum of value rows, without materialising any
[Q, 4D, C] volume, in parallel over (direction, hypothesis, query). It computes exactly what
`epipolar_attention.attend` computes (the pure-JAX path used on accelerators and for gradients);
`tests/test_model.py` pins the two together.
"""

from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; keep the module importable
    numba = None


def _kernel(s0, v0, i0, w0, s1, v1, i1, w1, out0, out1):  # pragma: no cover - numba
    # Both directions of a chunk of hypotheses in one parallel loop over (direction, b, q).
    # Per direction: scores [Q, P, H], values [P, C], idx/w [B, Q, D, 4], out [B, Q, C].
    nb, nq, nd = i0.shape[0], i0.shape[1], i0.shape[2]
    nh = s0.shape[2]
    nc = v0.shape[1]
    hd = nc // nh
    for job in numba.prange(2 * nb * nq):
        first = job < nb * nq
        scores = s0 if first else s1
        values = v0 if first else v1
        idx = i0 if first else i1
        w = w0 if first else w1
        out = out0 if first else out1
        b = (job // nq) % nb
        q = job % nq
        logits = np.zeros((nd, nh), np.float32)
        for d in range(nd):
            for t in range(4):
                wt = w[b, q, d, t]
                if wt != 0.0:
                    p = idx[b, q, d, t]
                    for h in range(nh):
                        logits[d, h] += wt * scores[q, p, h]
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
                            acc[o + k] += c * values[p, o + k]
        for k in range(nc):
            out[b, q, k] = acc[k]


_compiled = None


def available() -> bool:
    """Whether the kernel can run (numba importable)."""
    return numba is not None


def epipolar_attend_cpu(ab: tuple[np.ndarray, ...], ba: tuple[np.ndarray, ...]
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Host implementation of epipolar attention, both directions of a batch of hypotheses.

    Args:
      ab, ba: one tuple per direction of (scores [Q, P, H] float32 score maps, values [P, C]
        float32 projected values, idx [B, Q, D, 4] int32 flat bilinear tap indices into P,
        w [B, Q, D, 4] float32 tap weights, zero off the map).
    Returns:
      (messages_ab, messages_ba), [B, Q, C] float32 each (heads concatenated).
    """
    global _compiled
    if _compiled is None:
        # Only contraction into FMAs: no reassociation, so sums keep their order.
        _compiled = numba.njit(parallel=True, fastmath={"contract"}, cache=True,
                               nogil=True)(_kernel)
    args, outs = [], []
    for scores, values, idx, w in (ab, ba):
        if scores.ndim != 3 or values.ndim != 2 or idx.ndim != 4 or idx.shape != w.shape:
            raise ValueError(f"bad kernel inputs: scores {scores.shape}, values {values.shape}, "
                             f"idx {idx.shape}, w {w.shape}")
        args += [np.ascontiguousarray(scores, np.float32), np.ascontiguousarray(values, np.float32),
                 np.ascontiguousarray(idx, np.int32), np.ascontiguousarray(w, np.float32)]
        outs.append(np.empty((idx.shape[0], idx.shape[1], values.shape[1]), np.float32))
    if args[2].shape != args[6].shape:
        raise ValueError("both directions must have the same number of hypotheses and queries")
    _compiled(*args, *outs)
    return outs[0], outs[1]
