"""The host epipolar kernel's hypothesis tiles and its 8-head specialisation change no bit; its
vectorisable exp is accurate.

`tests/test_scoring.py` pins the kernel to the pure-JAX attention at a float32 tolerance; these
pin the kernel's own restructurings exactly: the softmax runs over a tile of hypotheses at once, and
the official model's 8 heads x 16 channels have their own compiled path.
"""

from __future__ import annotations

import numpy as np
import pytest

from fsnet_jax.runtime import epipolar_kernel as kernel

pytestmark = pytest.mark.skipif(not kernel.available(), reason="numba is not installed")

MAP_HW = (6, 7)


def _direction(rng: np.random.Generator, nb: int, nq: int, nd: int, nh: int, nc: int):
    """(scores [Q, P, H], values [P, C], positions [B, Q, D, 2]) with the edge cases: samples
    off the map, NaN samples, and logits spread enough that some softmax weights underflow."""
    p = MAP_HW[0] * MAP_HW[1]
    scores = (rng.normal(size=(nq, p, nh)) * 30.0).astype(np.float32)
    values = rng.normal(size=(p, nc)).astype(np.float32)
    pos = rng.uniform(-3.0, 9.0, size=(nb, nq, nd, 2)).astype(np.float32)
    pos[0, 0, 1] = np.nan
    pos[1, -1, :2, 0] = np.nan
    # Read-only as the scorer passes them (views of JAX arrays): the same compiled signature.
    values.setflags(write=False)
    pos.setflags(write=False)
    return scores, values, pos


@pytest.mark.parametrize("nh, nc", [(8, 128), (2, 6)])
def test_hypothesis_tiles_do_not_change_the_messages(nh, nc):
    # More hypotheses than one softmax tile: every hypothesis' messages are bitwise those it
    # gets alone in a call.
    rng = np.random.default_rng(0)
    nb = kernel._B_TILE + 3
    ab = _direction(rng, nb, 3, 9, nh, nc)
    ba = _direction(rng, nb, 3, 9, nh, nc)
    msg_ab, msg_ba = kernel.epipolar_attend_cpu(ab, ba, MAP_HW)
    assert np.isfinite(msg_ab).all() and np.isfinite(msg_ba).all()
    for b in range(nb):
        one_ab, one_ba = kernel.epipolar_attend_cpu(
            ab[:2] + (ab[2][b:b + 1],), ba[:2] + (ba[2][b:b + 1],), MAP_HW)
        np.testing.assert_array_equal(one_ab[0], msg_ab[b])
        np.testing.assert_array_equal(one_ba[0], msg_ba[b])


def test_official_head_layout_matches_the_general_path():
    # The constant-size path for 8 heads x 16 channels computes the same bits as the general one.
    rng = np.random.default_rng(1)
    nb, nq, nd, nh, nc = 5, 3, 9, 8, 128
    scores, values, pos = _direction(rng, nb, nq, nd, nh, nc)
    kernel.epipolar_attend_cpu((scores, values, pos), (scores, values, pos), MAP_HW)  # compiles
    outs = []
    for attend in (kernel._attend_8x16, kernel._attend_general):
        out = np.full((nb, nq, nc), np.nan, np.float32)
        for q in range(nq):
            attend(scores[q], values, pos, out, q, 0, nb, np.empty((nb, nd, 4), np.int64),
                   np.empty((nb, nd, 4), np.float32), np.empty(nd * nb * nh, np.float32),
                   np.empty(nb * nh, np.float32), np.empty(nb * nh, np.float32),
                   np.empty(nd * nb * nh, np.int32), *MAP_HW)
        outs.append(out)
    assert np.isfinite(outs[0]).all()
    np.testing.assert_array_equal(outs[0], outs[1])


def test_no_hypotheses_give_empty_messages():
    rng = np.random.default_rng(2)
    ab = _direction(rng, 2, 3, 9, 2, 6)
    none = np.zeros((0, 3, 9, 2), np.float32)
    none.setflags(write=False)  # as _direction's: the same compiled signature
    empty = ab[:2] + (none,)
    msg_ab, msg_ba = kernel.epipolar_attend_cpu(empty, empty, MAP_HW)
    assert msg_ab.shape == msg_ba.shape == (0, 3, 6)


def test_every_head_gets_the_messages_it_gets_alone_across_head_masks():
    # The value loop visits a sample's heads with nonzero softmax weights through 64-bit masks:
    # 70 heads span two masks (the second partly filled). Each head's channels depend only on
    # that head's scores and values, so they must be bitwise those of the head on its own (one
    # head: one bit). The scores' spread (see _direction) makes some weights exactly 0.
    rng = np.random.default_rng(3)
    nh, hd = 70, 2
    ab = _direction(rng, 3, 2, 9, nh, nh * hd)
    ba = _direction(rng, 3, 2, 9, nh, nh * hd)
    msg_ab, msg_ba = kernel.epipolar_attend_cpu(ab, ba, MAP_HW)
    assert np.isfinite(msg_ab).all() and np.isfinite(msg_ba).all()

    def one_head(direction, h):
        scores, values, pos = direction
        values = np.ascontiguousarray(values[:, h * hd:(h + 1) * hd])
        values.setflags(write=False)  # as _direction's: the same compiled signature
        return np.ascontiguousarray(scores[..., h:h + 1]), values, pos

    for h in (0, 1, 62, 63, 64, 69):
        alone_ab, alone_ba = kernel.epipolar_attend_cpu(one_head(ab, h), one_head(ba, h), MAP_HW)
        assert np.any(alone_ab != 0) and np.any(alone_ba != 0)
        np.testing.assert_array_equal(alone_ab, msg_ab[..., h * hd:(h + 1) * hd])
        np.testing.assert_array_equal(alone_ba, msg_ba[..., h * hd:(h + 1) * hd])


def test_inconsistent_shapes_are_refused():
    # The compiled kernel does no bounds checks, so shapes that disagree must not reach it.
    rng = np.random.default_rng(5)
    scores, values, pos = _direction(rng, 2, 3, 9, 2, 6)
    for bad in ((scores, values[:-1], pos), (scores[:-1], values, pos),
                (scores, values[:, :5], pos), (scores, values, pos[:, :, :0])):
        with pytest.raises(ValueError, match="bad kernel inputs"):
            kernel.epipolar_attend_cpu(bad, bad, MAP_HW)


def test_host_kernel_exp_is_accurate_and_flushes_only_negligible_terms():
    # The kernel's vectorisable exp: within a few ulp of libm's on the softmax's range, and
    # exactly 0 below -60 (terms under 1e-26 of the largest, which is 1).
    from fsnet_jax.runtime import epipolar_kernel

    x = np.concatenate([-np.logspace(-8, np.log10(60.0), 4000), [0.0, -59.999, -60.0, -61.0,
                                                                 -200.0]]).astype(np.float32)
    got = x.copy()
    epipolar_kernel._exp_jit(got, np.empty(x.size, np.int32))
    ref = np.exp(x.astype(np.float64))
    kept = x > -60.0
    np.testing.assert_allclose(got[kept], ref[kept], rtol=4 * np.finfo(np.float32).eps, atol=0)
    assert np.all(got[~kept] == 0.0)
    assert got[x == 0.0][0] == 1.0

