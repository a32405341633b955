"""Winograd 3x3 convolutions (`layers.conv3x3_winograd_rows`) and the model's filters for them."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fsnet_testing import random_images, random_variables, tiny_config

from fsnet_jax.models.fsnet import FSNet, Geometry, with_winograd_filters
from fsnet_jax.models.layers import (
    WINOGRAD_FILTERS,
    Conv2d,
    conv3x3_winograd_rows,
    winograd_filters,
)
from fsnet_jax.preprocessing import preprocess


def direct_conv_float64(x: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """The 3x3 stride-1 conv with one pixel of zero padding, summed in float64 by NumPy."""
    b, h, w, _ = x.shape
    xp = np.pad(x.astype(np.float64), ((0, 0), (1, 1), (1, 1), (0, 0)))
    out = np.zeros((b, h, w, kernel.shape[-1]))
    for dy in range(3):
        for dx in range(3):
            out += xp[:, dy:dy + h, dx:dx + w] @ kernel[dy, dx].astype(np.float64)
    return out


@pytest.mark.parametrize("shape", [(2, 12, 16, 8, 5), (1, 7, 13, 3, 4), (1, 5, 1, 2, 3),
                                   (3, 9, 6, 16, 16), (1, 4, 10, 64, 32), (2, 1, 9, 4, 6)])
def test_winograd_conv_is_the_conv(shape):
    """Every output pixel, also where the width is not a multiple of the 4-column tiles (the
    padding columns must not leak in) or is below one tile. float32 Winograd F(4, 3) rounds a
    few times worse than the direct sum (its transforms weigh inputs by up to 5 and outputs by
    up to 8): measured up to 5e-6 of the output's largest magnitude at 256 channels (direct:
    1.6e-6), 2e-6 at 64; a wrong transform entry, offset or crop is off by O(1)."""
    b, h, w, cin, cout = shape
    rng = np.random.default_rng(sum(shape))
    x = rng.normal(size=(b, h, w, cin)).astype(np.float32)
    kernel = (rng.normal(size=(3, 3, cin, cout)) / np.sqrt(9 * cin)).astype(np.float32)
    expected = direct_conv_float64(x, kernel)
    got = np.asarray(jax.jit(conv3x3_winograd_rows)(x, winograd_filters(kernel)))
    assert got.shape == expected.shape and got.dtype == np.float32
    np.testing.assert_allclose(got, expected, rtol=0, atol=2e-5 * np.abs(expected).max())


def test_winograd_needs_a_3x3_kernel_and_its_six_filters():
    with pytest.raises(ValueError, match="3x3 kernel"):
        winograd_filters(jnp.zeros((5, 5, 2, 2)))
    filters = winograd_filters(jnp.zeros((3, 3, 2, 2)))
    with pytest.raises(ValueError, match="6 \\[3, 1, Cin, Cout\\] kernels"):
        conv3x3_winograd_rows(jnp.zeros((1, 4, 4, 2)), filters[:5])
    with pytest.raises(ValueError, match="6 \\[3, 1, Cin, Cout\\] kernels"):
        conv3x3_winograd_rows(jnp.zeros((1, 4, 4, 2)), (jnp.zeros((3, 3, 2, 2)),) * 6)


def test_conv2d_uses_winograd_only_for_float32_3x3_stride_1_convs_on_larger_maps():
    """Same parameters with and without it; outputs close where it applies and the same bits
    everywhere else (strides, other kernel sizes, tiny outputs, bfloat16)."""
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(2, 8, 8, 6)), jnp.float32)
    cases = [(3, 1, jnp.float32, False), (3, 2, jnp.float32, True), (1, 1, jnp.float32, True),
             (7, 1, jnp.float32, True), (3, 1, jnp.bfloat16, True)]
    for k, stride, dtype, same_bits in cases:
        plain, wino = (Conv2d(5, k, stride, dtype=dtype, winograd=flag) for flag in (False, True))
        params = plain.init(jax.random.PRNGKey(k), x)
        assert (jax.tree.structure(wino.init(jax.random.PRNGKey(k), x))
                == jax.tree.structure(params))
        y0, y1 = (np.asarray(m.apply(params, x), np.float32) for m in (plain, wino))
        if same_bits:
            np.testing.assert_array_equal(y1, y0, err_msg=f"k={k} stride={stride} {dtype}")
        else:
            assert not np.array_equal(y1, y0)  # Winograd did run: other rounding
            np.testing.assert_allclose(y1, y0, rtol=0, atol=2e-5 * np.abs(y0).max())
    tiny = jnp.asarray(rng.normal(size=(1, 4, 4, 6)), jnp.float32)  # 16 outputs: patch matmul
    params = Conv2d(5, 3).init(jax.random.PRNGKey(0), tiny)
    np.testing.assert_array_equal(Conv2d(5, 3, winograd=True).apply(params, tiny),
                                  Conv2d(5, 3).apply(params, tiny))


def test_the_model_has_the_same_variables_with_winograd():
    """Checkpoints load into either: the flag changes only how the convolutions are computed."""
    config = tiny_config()
    s = config.image_size
    img = jnp.zeros((1, s, s, 3))
    geo = Geometry(*(jnp.zeros((1, 2)) for _ in range(4)))
    shapes = []
    for flag in (False, True):
        model = FSNet.from_config(config, winograd=flag)
        shapes.append(jax.eval_shape(
            lambda m=model: m.init(jax.random.PRNGKey(0), img, img, jnp.eye(3)[None], geo)))
    assert shapes[0] == shapes[1]


def _tiny_winograd_model_and_images():
    config = tiny_config()
    a, b = (jnp.asarray(preprocess(x, config.image_size).image)
            for x in random_images(96, seed=6, height=72))
    return FSNet.from_config(config, winograd=True), random_variables(config, seed=7), a, b


def test_the_precomputed_filters_are_those_of_the_winograd_convolutions():
    """`with_winograd_filters` holds filters for exactly the convolutions that use Winograd
    (tiny model: 3x3 stride-1 convs on maps above 16 pixels, not layer4's 4x4 maps nor the
    strided first convs of layer2-4), equal to the kernels' own transforms."""
    model, variables, _, _ = _tiny_winograd_model_and_images()
    filters = with_winograd_filters(model, variables)[WINOGRAD_FILTERS]["extractor"]
    convs = {f"{block}/{name}" for block, sub in filters.items()
             for name in (sub if "filters" not in sub else [""])}
    assert convs == {"layer1_0/conv1", "layer1_0/conv2", "layer1_1/conv1", "layer1_1/conv2",
                     "layer2_0/conv2", "layer2_1/conv1", "layer2_1/conv2", "layer3_0/conv2",
                     "layer3_1/conv1", "layer3_1/conv2", "layer2_outconv2_conv0/",
                     "layer2_outconv2_conv3/", "layer3_outconv2_conv0/",
                     "layer3_outconv2_conv3/"}
    kernel = variables["params"]["extractor"]["layer3_1"]["conv2"]["kernel"]
    for got, expected in zip(filters["layer3_1"]["conv2"]["filters"], winograd_filters(kernel),
                             strict=True):
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-7)
    plain = FSNet.from_config(tiny_config())
    assert with_winograd_filters(plain, variables) is variables


def test_encoding_reads_the_precomputed_filters_and_matches_computing_them_inline():
    model, variables, a, b = _tiny_winograd_model_and_images()
    prepared = with_winograd_filters(model, variables)
    encode = jax.jit(lambda v: model.apply(v, a, b, method=FSNet.encode))
    inline, precomputed = encode(variables), encode(prepared)
    for x, y in zip(jax.tree.leaves(inline), jax.tree.leaves(precomputed), strict=True):
        # The same transform, compiled in another program: float32 rounding at most.
        np.testing.assert_allclose(y, x, rtol=0, atol=1e-5 * np.abs(x).max())
    zeroed = {**prepared, WINOGRAD_FILTERS: jax.tree.map(jnp.zeros_like,
                                                         prepared[WINOGRAD_FILTERS])}
    assert not np.allclose(encode(zeroed).feat_a, precomputed.feat_a)  # they are what it uses
