from __future__ import annotations

import numpy as np
import pytest

from vpp4dc.errors import InputError
from vpp4dc.geometry.hints import Hints
from vpp4dc.projection.pattern import AdaptivePattern, RandomPattern, RGBPattern, luminance, patch_offsets
from vpp4dc.datasets.hint_sampling import sample_random_hints


def hints_at(points, shape, d=4.0):
    ys, xs = zip(*points)
    return Hints(y=list(ys), x=list(xs), disparity=[d] * len(points), shape=shape)


def test_patch_offsets_raster_order():
    dy, dx = patch_offsets(3)
    assert dy.tolist() == [-1, -1, -1, 0, 0, 0, 1, 1, 1]
    assert dx.tolist() == [-1, 0, 1, -1, 0, 1, -1, 0, 1]


@pytest.mark.parametrize("size", [0, 2, 4, 11, -1])
def test_patch_size_is_validated(size):
    with pytest.raises(InputError, match="patch_size"):
        RandomPattern(patch_size=size)


def test_random_values_are_seeded_and_independent_of_the_selection():
    h = hints_at([(5, 5), (10, 12), (3, 20)], (16, 24))
    p = RandomPattern(patch_size=3)
    allk = np.repeat(np.arange(9), 3), np.tile(np.arange(3), 9)
    full = p.values(h, None, np.random.default_rng(1), allk[1], allk[0])
    again = p.values(h, None, np.random.default_rng(1), allk[1], allk[0])
    assert np.array_equal(full, again)
    part = p.values(h, None, np.random.default_rng(1), np.array([2, 0]), np.array([4, 8]))
    pick = [np.flatnonzero((allk[1] == 2) & (allk[0] == 4))[0], np.flatnonzero((allk[1] == 0) & (allk[0] == 8))[0]]
    assert np.array_equal(part, full[pick])
    other = p.values(h, None, np.random.default_rng(2), allk[1], allk[0])
    assert not np.array_equal(full, other)
    assert full.dtype == np.float32 and full.min() >= 0 and full.max() <= 255


def test_random_uniform_and_grey():
    h = hints_at([(5, 5), (10, 12)], (16, 24))
    p = RandomPattern(patch_size=5, uniform=True, colour=False)
    k = np.arange(25)
    v = p.values(h, None, np.random.default_rng(0), np.zeros(25, np.int64), k)
    assert v.shape == (25, 1) and (v == v[0]).all()


def test_rgb_pattern_shows_the_image():
    g = np.random.default_rng(0)
    img = g.integers(0, 256, (16, 24, 3)).astype(np.float32)
    h = hints_at([(5, 5), (10, 12)], (16, 24))
    p = RGBPattern(patch_size=3)
    dy, dx = patch_offsets(3)
    k = np.arange(9)
    v = p.values(h, img, np.random.default_rng(0), np.ones(9, np.int64), k)
    assert np.array_equal(v, img[10 + dy, 12 + dx])
    vu = RGBPattern(patch_size=3, uniform=True).values(h, img, None, np.ones(9, np.int64), k)
    assert (vu == img[10, 12]).all()
    with pytest.raises(InputError, match="needs the RGB image"):
        p.weights(h, None)


def test_adaptive_weights_follow_the_papers_formula():
    g = np.random.default_rng(3)
    img = np.repeat(g.integers(0, 256, (20, 30, 1)), 3, axis=2).astype(np.float32)
    img[:, :15] = 100.0  # a flat region where the patch grows to the full square
    sparse = np.zeros((20, 30), np.float32)
    sparse[[2, 10, 10, 18], [3, 7, 20, 28]] = 5.0
    h = Hints.from_disparity_map(sparse)
    p = AdaptivePattern(patch_size=5, sigma_xy=1.0, sigma_i=1.0, threshold=0.001)
    w = p.weights(h, img)
    grey = np.rint(luminance(img))
    dy, dx = patch_offsets(5)
    for i in range(len(h)):
        for k in range(25):
            y, x = h.y[i] + dy[k], h.x[i] + dx[k]
            if not (0 <= y < 20 and 0 <= x < 30):
                assert w[k, i] == 0
                continue
            expect = np.exp(-(dy[k] ** 2 + dx[k] ** 2) / 2.0 - (grey[y, x] - grey[h.y[i], h.x[i]]) ** 2 / 2.0)
            if dy[k] == 0 and dx[k] == 0:
                assert w[k, i] == 1.0
            elif expect > 0.001:
                assert w[k, i] == pytest.approx(expect, rel=1e-5)
            else:
                assert w[k, i] == 0
    flat_hint = int(np.flatnonzero((h.y == 10) & (h.x == 7))[0])
    assert (w[:, flat_hint] > 0).all()  # full 5x5 in the flat region
    textured = int(np.flatnonzero((h.y == 10) & (h.x == 20))[0])
    assert (w[:, textured] > 0).sum() < 25


def test_adaptive_parameters_are_validated():
    with pytest.raises(InputError, match="sigma_xy"):
        AdaptivePattern(sigma_xy=0)
    with pytest.raises(InputError, match="threshold"):
        AdaptivePattern(threshold=1.5)


def test_hints_validation_and_round_trip():
    d = np.zeros((5, 6), np.float32)
    d[1, 2], d[4, 5] = 3.5, 1.25
    h = Hints.from_disparity_map(d)
    assert len(h) == 2 and np.array_equal(h.to_map(), d)
    with pytest.raises(InputError, match="share a pixel"):
        Hints(y=[1, 1], x=[2, 2], disparity=[1, 2], shape=(5, 6))
    with pytest.raises(InputError, match="outside"):
        Hints(y=[5], x=[0], disparity=[1], shape=(5, 6))
    with pytest.raises(InputError, match="finite and > 0"):
        Hints(y=[0], x=[0], disparity=[0], shape=(5, 6))
    with pytest.raises(InputError, match="same length"):
        Hints(y=[0, 1], x=[0], disparity=[1], shape=(5, 6))


def test_random_hint_sampling():
    gt = np.zeros((20, 20), np.float32)
    gt[::2] = 3.0
    s, rec = sample_random_hints(gt, density=0.1, seed=4)
    assert rec.count == 20 and (s > 0).sum() == 20 and ((s == 0) | (s == 3.0)).all()
    assert (gt[s > 0] > 0).all()
    s2, _ = sample_random_hints(gt, density=0.1, seed=4)
    assert np.array_equal(s, s2)
    with pytest.raises(InputError, match="exactly one"):
        sample_random_hints(gt)
    with pytest.raises(InputError, match="no valid pixel"):
        sample_random_hints(np.zeros((3, 3)), count=1)


@pytest.mark.parametrize("seed", range(12))
def test_adaptive_weights_from_taps_alone_equal_the_band_computation(seed, monkeypatch):
    """Sparse hints take the grey levels of their taps only; the weights must not change."""
    g = np.random.default_rng(seed)
    h, w = int(g.integers(5, 120)), int(g.integers(5, 160))
    img = g.uniform(-30, 300, (h, w, 3)).astype(np.float32) if seed % 3 == 0 else \
        g.integers(0, 256, (h, w, 3)).astype(np.float32)
    n = int(g.integers(1, max(2, h * w // 20)))
    flat = g.choice(h * w, n, replace=False)
    hints = Hints(y=flat // w, x=flat % w, disparity=np.ones(n), shape=(h, w))
    for ps, sigma in ((3, 1.0), (5, 8.0), (9, 40.0)):
        pattern = AdaptivePattern(patch_size=ps, sigma_i=sigma)
        monkeypatch.setattr(AdaptivePattern, "_sparse", staticmethod(lambda taps, band: False))
        band = pattern.weights(hints, img)
        monkeypatch.setattr(AdaptivePattern, "_sparse", staticmethod(lambda taps, band: True))
        taps = pattern.weights(hints, img)
        assert taps.dtype == band.dtype == np.float32 and taps.shape == band.shape
        np.testing.assert_array_equal(taps, band)


@pytest.mark.parametrize("shape", [(7, 3), (40, 741), (352, 1216), (1, 1)])
def test_luminance_is_per_pixel_and_the_same_compiled_or_not(shape, monkeypatch):
    """Each pixel's grey level is the float32 formula's, wherever it sits: a band of rows and a
    gathered row give the full image's values (OpenCV's conversion differs by an ulp between its
    vector loop and its tail), with or without the compiled module."""
    import cv2

    import vpp4dc.projection.pattern as pt

    g = np.random.default_rng(shape[1])
    img = g.uniform(-20, 280, (*shape, 3)).astype(np.float32)
    img.reshape(-1)[:: 97] = g.integers(0, 256, img.reshape(-1)[:: 97].size)  # and integer levels
    cr, cg, cb = pt.BT601
    expected = (img[..., 0] * cr + img[..., 1] * cg) + img[..., 2] * cb
    full, grey = luminance(img), pt.rounded_grey(img)
    assert full.dtype == np.float32 and np.array_equal(full, expected)
    assert grey.dtype == np.uint8 and np.array_equal(grey, np.clip(np.rint(expected), 0, 255).astype(np.uint8))
    h, w = shape
    assert np.array_equal(luminance(img[h // 2 :]), full[h // 2 :])
    assert np.array_equal(luminance(img[:, ::-1].reshape(1, h * w, 3)).reshape(h, w)[:, ::-1], full)
    # within an ulp of OpenCV's (which it replaces)
    assert np.allclose(full, cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), rtol=1e-6, atol=1e-4)
    monkeypatch.setattr(pt, "_kernels", None)
    assert np.array_equal(luminance(img), full) and np.array_equal(pt.rounded_grey(img), grey)
    odd = img.copy()
    odd[0, 0] = [np.nan, 0, 0]
    if h * w > 1:
        odd.reshape(-1, 3)[-1] = [np.inf, np.inf, np.inf]
    numpy_grey = pt.rounded_grey(odd)
    monkeypatch.undo()
    compiled_grey = pt.rounded_grey(odd)
    assert np.array_equal(numpy_grey, compiled_grey) and compiled_grey[0, 0] == 0  # NaN: 0
    assert h * w == 1 or compiled_grey.reshape(-1)[-1] == 255
