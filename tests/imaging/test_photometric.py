"""Photometric normalizations on a real Sentinel-2 crop: what each promises, on valid pixels only."""

import numpy as np
import pytest

from geoloc.errors import ConfigError
from geoloc.imaging.photometric import clahe, gradient, normalize, standardize
from geoloc.synthetic import load_real_crop


@pytest.fixture(scope="module")
def crop():
    img = load_real_crop("s2-b04", 256)
    mask = np.ones(img.shape, bool)
    mask[:, :40] = False  # a nodata strip
    return np.where(mask, img, 0).astype(np.uint8), mask


def test_standardize_centres_and_scales_valid_pixels(crop):
    img, mask = crop
    dark = (img // 4).astype(np.uint8)  # the same scene, a quarter of the contrast
    a, b = standardize(img, mask), standardize(dark, mask)
    assert abs(float(a[mask].mean()) - 127.5) < 6 and abs(float(b[mask].mean()) - 127.5) < 6
    assert np.corrcoef(a[mask].astype(float), b[mask].astype(float))[0, 1] > 0.98  # contrast no longer matters
    assert (a[~mask] == 0).all()
    rgb = np.dstack([img, dark, img])
    out = standardize(rgb, mask)
    assert out.shape == rgb.shape and abs(float(out[..., 1][mask].std()) - float(out[..., 0][mask].std())) < 3


def test_clahe_raises_local_contrast_of_a_flat_looking_image(crop):
    img, mask = crop
    flat = (100 + img // 8).astype(np.uint8)
    out = clahe(flat, mask)
    assert out[mask].std() > 2 * flat[mask].std() and (out[~mask] == 0).all()


def test_gradient_is_zero_on_flat_ground_and_high_on_edges():
    img = np.full((64, 64), 90, np.uint8)
    img[:, 32:] = 200
    g = gradient(img, np.ones(img.shape, bool))
    assert g[:, :28].max() == 0 and g[:, 31:33].min() > 200


def test_normalize_dispatches_and_refuses_unknown_modes(crop):
    img, mask = crop
    assert normalize(img, mask, "none") is img
    np.testing.assert_array_equal(normalize(img, mask, "clahe"), clahe(img, mask))
    with pytest.raises(ConfigError, match="unknown photometric"):
        normalize(img, mask, "sepia")
