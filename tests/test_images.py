"""Tests for forward.images: procedurally generated monitor test images."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from forward.images import IMAGE_NAMES, LUMA, make_image

SIZES = [(4, 4), (5, 7), (16, 16), (30, 30), (33, 64), (64, 20), (256, 256)]
COLOURED = ("coin", "candy", "pumpkin")
NEUTRAL = ("smiley", "checker", "bar")


def test_image_names():
    assert IMAGE_NAMES == ("smiley", "coin", "candy", "pumpkin", "checker", "bar")


@pytest.mark.parametrize("rgb", [False, True])
@pytest.mark.parametrize("rows, cols", SIZES)
@pytest.mark.parametrize("name", IMAGE_NAMES)
def test_shape_dtype_range(name, rows, cols, rgb):
    img = make_image(name, rows, cols, rgb=rgb)
    assert img.dtype == np.float64
    assert img.shape == ((rows, cols, 3) if rgb else (rows, cols))
    assert np.all(np.isfinite(img))
    assert img.min() >= 0.0 and img.max() <= 1.0
    assert img.max() > 0.0


@pytest.mark.parametrize("name", IMAGE_NAMES)
def test_cols_defaults_to_rows_and_tiny_sizes_work(name):
    assert make_image(name, 12).shape == (12, 12)
    assert np.array_equal(make_image(name, 12), make_image(name, 12, 12))
    assert make_image(name, 1).shape == (1, 1)
    assert make_image(name, 1, 3, rgb=True).shape == (1, 3, 3)


@pytest.mark.parametrize("name", IMAGE_NAMES)
def test_every_image_has_exact_black_pixels(name):
    assert make_image(name, 32).min() == 0.0
    assert make_image(name, 32, rgb=True).min() == 0.0


@pytest.mark.parametrize("black_level", [0.07, 0.3, 0.9])
@pytest.mark.parametrize("rgb", [False, True])
@pytest.mark.parametrize("name", IMAGE_NAMES)
def test_black_level_mapping(name, rgb, black_level):
    base = make_image(name, 40, 24, rgb=rgb)
    img = make_image(name, 40, 24, rgb=rgb, black_level=black_level)
    assert img.min() == black_level
    assert np.all(img[base == 0.0] == black_level)
    assert img.max() <= 1.0
    np.testing.assert_allclose(img, black_level + (1 - black_level) * base, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", NEUTRAL)
@pytest.mark.parametrize("black_level", [0.0, 0.07])
def test_bright_features_reach_one(name, black_level):
    assert make_image(name, 32, black_level=black_level).max() == pytest.approx(1.0, abs=1e-12)


@settings(max_examples=30, deadline=None)
@given(name=st.sampled_from(IMAGE_NAMES), rows=st.integers(1, 48), cols=st.integers(1, 48),
       black_level=st.floats(0.0, 0.999), rgb=st.booleans())
def test_range_property(name, rows, cols, black_level, rgb):
    img = make_image(name, rows, cols, black_level=black_level, rgb=rgb)
    assert img.min() >= black_level and img.max() <= 1.0


@pytest.mark.parametrize("n", [32, 64, 256])
def test_smiley_black_background_and_two_large_uniform_grey_regions(n):
    img = make_image("smiley", n)
    assert np.mean(img == 0.0) > 0.15
    values, counts = np.unique(img[img > 0.0], return_counts=True)
    grey = values[np.argmax(counts)]
    assert 0.1 < grey < 0.5
    assert counts.max() > 0.3 * img.size
    labels, n_regions = ndimage.label(img == grey)
    sizes = np.sort(np.bincount(labels.ravel())[1:])[::-1]
    assert n_regions >= 2
    assert sizes[1] > 0.08 * img.size
    assert np.any(img == 1.0)


def test_smiley_eyes_above_and_grin_below():
    img = make_image("smiley", 64)
    white = img == 1.0
    centre_white_rows = np.flatnonzero(white[:, 28:36].any(axis=1))
    assert centre_white_rows.size > 0 and centre_white_rows.min() > 40
    assert white[:32, :24].any() and white[:32, 40:].any()
    assert not white[:32, 28:36].any()


@pytest.mark.parametrize("name", ["smiley", "bar"])
def test_exactly_left_right_symmetric(name):
    img = make_image(name, 40, 40, rgb=True)
    assert np.array_equal(img, img[:, ::-1])


@pytest.mark.parametrize("name", ["coin", "candy", "pumpkin"])
def test_nearly_left_right_symmetric_apart_from_highlights(name):
    img = make_image(name, 40, 40, rgb=True)
    same = np.all(img == img[:, ::-1], axis=-1)
    assert same.mean() > 0.9


@pytest.mark.parametrize("name", NEUTRAL)
def test_neutral_images_have_equal_channels(name):
    img = make_image(name, 33, 20, rgb=True)
    assert np.array_equal(img[..., 0], img[..., 1])
    assert np.array_equal(img[..., 1], img[..., 2])


@pytest.mark.parametrize("name", COLOURED)
def test_colour_images_have_distinct_channels(name):
    img = make_image(name, 64, rgb=True)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    assert np.abs(r - g).max() > 0.2
    assert np.abs(g - b).max() > 0.2
    assert np.abs(r - b).max() > 0.2
    assert not np.allclose(np.corrcoef(r.ravel(), b.ravel())[0, 1], 1.0)


def _hue_fraction(img, cond):
    return np.mean(cond(img[..., 0], img[..., 1], img[..., 2]))


def test_colour_hues_match_the_names():
    coin = make_image("coin", 64, rgb=True)
    assert _hue_fraction(coin, lambda r, g, b: (r > g) & (g > b + 0.2)) > 0.5
    candy = make_image("candy", 64, rgb=True)
    assert _hue_fraction(candy, lambda r, g, b: (r > 0.8) & (g > 0.7) & (b < 0.3)) > 0.1
    assert _hue_fraction(candy, lambda r, g, b: (r > g + 0.3) & (b > g)) > 0.03
    pumpkin = make_image("pumpkin", 64, rgb=True)
    orange = _hue_fraction(pumpkin, lambda r, g, b: (r > 0.7) & (g > 0.25) & (g < 0.6) & (b < 0.1))
    green = pumpkin[..., 1] > pumpkin[..., 0] + 0.2
    assert orange > 0.3
    assert green.any() and np.nonzero(green.any(axis=1))[0].max() < 32
    assert not np.array_equal(pumpkin[0], pumpkin[-1])
    assert np.all(pumpkin[:, 0].sum(axis=-1) > 0)


@pytest.mark.parametrize("black_level", [0.0, 0.07])
@pytest.mark.parametrize("rows, cols", [(4, 4), (30, 30), (33, 64)])
@pytest.mark.parametrize("name", IMAGE_NAMES)
def test_grey_is_luminance_of_rgb(name, rows, cols, black_level):
    grey = make_image(name, rows, cols, black_level=black_level)
    rgb = make_image(name, rows, cols, black_level=black_level, rgb=True)
    np.testing.assert_allclose(grey, rgb @ np.array([0.2126, 0.7152, 0.0722]), atol=1e-12)
    np.testing.assert_allclose(LUMA, [0.2126, 0.7152, 0.0722])


@pytest.mark.parametrize("name", IMAGE_NAMES)
def test_deterministic_and_fresh(name):
    a = make_image(name, 21, 17, rgb=True, black_level=0.07)
    b = make_image(name, 21, 17, rgb=True, black_level=0.07)
    assert np.array_equal(a, b)
    a[:] = 0.5
    assert np.array_equal(make_image(name, 21, 17, rgb=True, black_level=0.07), b)


@pytest.mark.parametrize("name", ["smiley", "coin", "candy", "pumpkin"])
def test_shapes_scale_with_size(name):
    small = make_image(name, 64) == 0.0
    large = make_image(name, 256) == 0.0
    assert abs(small.mean() - large.mean()) < 0.03
    coarse = large.reshape(64, 4, 64, 4).mean(axis=(1, 3)) > 0.5
    assert np.mean(coarse != small) < 0.05


def _runs(row):
    edges = np.flatnonzero(np.diff(row)) + 1
    return np.diff(np.concatenate([[0], edges, [row.size]]))


@pytest.mark.parametrize("rows, cols", [(4, 4), (16, 16), (24, 40), (64, 64), (256, 256)])
def test_checker_blocks_at_least_two_pixels(rows, cols):
    img = make_image("checker", rows, cols)
    assert set(np.unique(img)) == {0.0, 1.0}
    assert img[0, 0] == 1.0
    for line in (img[0], img[:, 0]):
        runs = _runs(line)
        assert len(runs) >= 2
        assert np.all(runs[:-1] >= 2) and len(set(runs[:-1])) == 1
    block = _runs(img[0])[0]
    assert img[block, 0] == 0.0 and img[block, block] == 1.0


def test_checker_small_is_two_by_two_blocks():
    expected = np.array([[1, 1, 0, 0], [1, 1, 0, 0], [0, 0, 1, 1], [0, 0, 1, 1]], float)
    assert np.array_equal(make_image("checker", 4), expected)


@pytest.mark.parametrize("rows, cols", [(4, 4), (5, 7), (30, 30), (20, 64), (1, 1)])
def test_bar_is_one_centred_vertical_bar(rows, cols):
    img = make_image("bar", rows, cols, black_level=0.07)
    assert np.all(img == img[0])
    bright = np.flatnonzero(img[0] == 1.0)
    assert bright.size >= 1
    assert np.all(np.diff(bright) == 1)
    assert np.all(np.delete(img[0], bright) == 0.07)
    assert abs(bright[0] - (cols - 1 - bright[-1])) <= 1


@pytest.mark.parametrize("bad", ["smily", "", "SMILEY", None])
def test_unknown_name(bad):
    with pytest.raises(ValueError, match="valid names") as info:
        make_image(bad, 8)
    for name in IMAGE_NAMES:
        assert name in str(info.value)


@pytest.mark.parametrize("bad", [0, -3, 2.5, 4.0, "4", True, None])
def test_bad_rows(bad):
    with pytest.raises(ValueError, match="rows"):
        make_image("smiley", bad)


@pytest.mark.parametrize("bad", [0, -1, 3.5, "8", False])
def test_bad_cols(bad):
    with pytest.raises(ValueError, match="cols"):
        make_image("coin", 8, bad)


def test_numpy_integer_sizes_accepted():
    assert make_image("candy", np.int64(6), np.int32(9)).shape == (6, 9)


@pytest.mark.parametrize("bad", [-0.01, 1.0, 1.5, math.nan, math.inf, "0.1", None])
def test_bad_black_level(bad):
    with pytest.raises(ValueError, match="black_level"):
        make_image("pumpkin", 8, black_level=bad)
