"""The preprocessing's resize option: the official bilinear path unchanged, the antialiased one
stable under sub-pixel shifts."""

import cv2
import numpy as np
import pytest

from fsnet_jax.errors import InputError
from fsnet_jax.preprocessing import crop_geometry, preprocess


def texture(shift: float, size: int = 240) -> np.ndarray:
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (size, size, 3)).astype(np.float32)
    M = np.float32([[1, 0, shift], [0, 1, 0]])
    return cv2.warpAffine(base, M, (size, size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT).clip(0, 255).astype(np.uint8)


def test_default_is_the_official_bilinear_resize():
    img = texture(0.0)[:, :200]
    a = preprocess(img, 64)
    b = preprocess(img, 64, resize="bilinear")
    np.testing.assert_array_equal(a.image, b.image)
    crop = img[20:220, :].astype(np.float32) / 255.0  # 240 x 200: the crop is centred in y
    want = cv2.resize(crop, (64, 64), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_allclose(a.image[0] * [0.229, 0.224, 0.225] + [0.485, 0.456, 0.406], want,
                               atol=1e-6)
    disp, scale = crop_geometry(240, 200, 64)
    np.testing.assert_array_equal(a.disp, disp)
    np.testing.assert_array_equal(a.scale, scale)
    np.testing.assert_array_equal(disp, [0, 20])


def test_area_resize_is_stable_under_subpixel_shifts():
    def corr(resize):
        a = preprocess(texture(0.0), 64, resize=resize).image.ravel()
        b = preprocess(texture(1.0), 64, resize=resize).image.ravel()
        return float(np.corrcoef(a, b)[0, 1])

    # White noise shifted by 1 px at 240 px (0.27 px at 64 px): bilinear sampling of every
    # 3.75th pixel aliases it (measured 0.29), area averaging keeps it (0.84).
    assert corr("area") > 0.75
    assert corr("bilinear") < 0.5


def test_unknown_resize_is_a_named_error():
    with pytest.raises(InputError, match="resize: expected one of"):
        preprocess(texture(0.0), 64, resize="cubic")
