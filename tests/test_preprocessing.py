"""The preprocessing: centre crop, resize (official bilinear, or antialiased as an option),
normalisation, and the crop geometry."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fsnet_jax.errors import InputError
from fsnet_jax.preprocessing import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    crop_geometry,
    preprocess,
    read_image,
)


@pytest.mark.parametrize("h, w, disp", [(480, 640, (80, 0)), (640, 480, (0, 80)),
                                        (101, 100, (0, 0)), (100, 103, (1, 0))])
def test_crop_geometry(h, w, disp):
    img = np.zeros((h, w, 3), np.uint8)
    out = preprocess(img, 64)
    s = min(h, w)
    np.testing.assert_array_equal(out.disp, disp)
    np.testing.assert_allclose(out.scale, [64 / s, 64 / s])
    assert out.image.shape == (1, 64, 64, 3) and out.image.dtype == np.float32


def test_geometry_maps_original_pixels_onto_the_network_image():
    # A single bright pixel in the original image must land where p -> (p - disp) * scale says.
    img = np.zeros((120, 200, 3), np.uint8)
    x, y = 130, 47
    img[y - 1:y + 2, x - 1:x + 2] = 255
    out = preprocess(img, 120)  # crop 120x120 at x offset 40, scale 1: pure crop
    net = out.image[0, :, :, 0] * IMAGENET_STD[0] + IMAGENET_MEAN[0]
    ys, xs = np.nonzero(net > 0.5)
    np.testing.assert_allclose([xs.mean(), ys.mean()], (np.array([x, y]) - out.disp) * out.scale)


def test_normalisation_and_channel_order():
    img = np.zeros((8, 8, 3), np.uint8)
    img[..., 0] = 255  # pure red
    out = preprocess(img, 8).image[0, 0, 0]
    np.testing.assert_allclose(out, (np.array([1.0, 0, 0]) - IMAGENET_MEAN) / IMAGENET_STD,
                               rtol=1e-6)


def test_gray_and_rgba_are_accepted():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (50, 60, 3)).astype(np.uint8)
    gray = rgb[..., 0]
    np.testing.assert_array_equal(preprocess(gray, 32).image,
                                  preprocess(np.repeat(gray[..., None], 3, 2), 32).image)
    np.testing.assert_array_equal(preprocess(gray[..., None], 32).image, preprocess(gray, 32).image)
    rgba = np.concatenate([rgb, np.full((50, 60, 1), 7, np.uint8)], axis=2)
    np.testing.assert_array_equal(preprocess(rgba, 32).image, preprocess(rgb, 32).image)


def test_bad_images():
    with pytest.raises(InputError, match="uint8"):
        preprocess(np.zeros((8, 8, 3), np.float32))
    with pytest.raises(InputError, match="HxWx3"):
        preprocess(np.zeros((8, 8, 2), np.uint8))
    with pytest.raises(InputError, match="empty"):
        preprocess(np.zeros((0, 8, 3), np.uint8))


def test_read_image(tmp_path):
    img = np.zeros((10, 12, 3), np.uint8)
    img[..., 2] = 200  # blue in RGB
    cv2.imwrite(str(tmp_path / "x.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    np.testing.assert_array_equal(read_image(tmp_path / "x.png"), img)
    (tmp_path / "bad.jpg").write_bytes(b"\xff\xd8 truncated")
    with pytest.raises(InputError, match="bad.jpg could not be decoded"):
        read_image(tmp_path / "bad.jpg")
    with pytest.raises(InputError, match="none.png does not exist"):
        read_image(tmp_path / "none.png")
    with pytest.raises(InputError, match="is a folder; expected an image file"):
        read_image(tmp_path)


# The resize option: the official bilinear path unchanged, the antialiased one stable under
# sub-pixel shifts.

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
