"""VPP augmentation (vpp4dc.training.augmentation): what it draws, and that it is a function of the seed."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vpp4dc.training.augmentation import ProceduralSource, StereoSource, VPPAugmentation, sample_rng
from vpp4dc.completion.baselines import nearest_interpolation
from vpp4dc.training.stereo_datasets import StereoFrame
from vpp4dc.errors import InputError

SRC = ProceduralSource(40, 56)


def _frame(seed: int):
    return SRC.frame(sample_rng(seed, 0), 0)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_sample_is_consistent(seed):
    image, ref = _frame(seed)
    aug = VPPAugmentation(crop=(32, 48))
    s = aug(sample_rng(seed, 1), image, ref)
    for a in (s.left, s.right, s.context):
        assert a.shape == (32, 48, 3) and a.dtype == np.float32 and a.min() >= 0 and a.max() <= 255
    for a in (s.hints, s.init, s.disparity):
        assert a.shape == (32, 48) and a.dtype == np.float32
    y0, x0 = s.info["crop"]
    assert np.array_equal(s.context, image[y0 : y0 + 32, x0 : x0 + 48].astype(np.float32))
    ok = ref[y0 : y0 + 32, x0 : x0 + 48] > 0
    assert np.allclose(s.disparity[ok], ref[y0 : y0 + 32, x0 : x0 + 48][ok] * s.info["scale"], rtol=1e-6)
    hint = s.hints > 0
    assert hint.any() and (s.disparity[hint] > 0).all()  # hints only where there is ground truth
    assert np.array_equal(s.init, nearest_interpolation(s.hints))
    assert np.array_equal(s.valid, (s.disparity > 0) & (s.disparity < 48))
    # the 95th percentile of the scaled disparity is the drawn fraction of the width
    assert 0.03 * 48 * 0.999 <= np.percentile(s.disparity[ok], 95) <= 0.25 * 48 * 1.001


def test_same_seed_same_sample():
    image, ref = _frame(1)
    aug = VPPAugmentation(crop=(32, 48))
    a, b = aug(sample_rng(5, 3), image, ref), aug(sample_rng(5, 3), image, ref)
    c = aug(sample_rng(5, 4), image, ref)
    for name in ("left", "right", "hints", "init", "disparity"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.left, c.left)


def test_clean_hints_are_the_ground_truth_and_are_painted():
    image, ref = _frame(2)
    aug = VPPAugmentation(noise=(0, 0), outliers=(0, 0), scanlines=0.0, density=(0.05, 0.05), patch_sizes=(3,),
                          adaptive=0.0)
    s = aug(sample_rng(0, 0), image, ref)
    hint = s.hints > 0
    assert np.array_equal(s.hints[hint], s.disparity[hint])
    assert abs(hint.sum() - 0.05 * (ref > 0).sum()) <= 1
    ys, xs = np.nonzero(hint)
    inside = xs - s.hints[hint] >= 0  # hints whose match lies inside the image are painted in both views
    painted = s.left.sum(axis=2) > 0
    assert painted[ys[inside], xs[inside]].mean() > 0.95
    assert (s.right.sum(axis=2) > 0).any()


def test_outliers_and_noise_change_the_hints():
    image, ref = _frame(3)
    aug = VPPAugmentation(noise=(0, 0), outliers=(0.5, 0.5), scanlines=0.0, density=(0.1, 0.1))
    s = aug(sample_rng(0, 0), image, ref)
    hint = s.hints > 0
    moved = ~np.isclose(s.hints[hint], s.disparity[hint], rtol=1e-6)
    assert 0.35 <= moved.mean() <= 0.55
    noisy = VPPAugmentation(noise=(0.05, 0.05), outliers=(0, 0), scanlines=0.0, density=(0.1, 0.1))
    s = noisy(sample_rng(0, 0), image, ref)
    hint = s.hints > 0
    rel = s.hints[hint] / s.disparity[hint] - 1
    assert 0.03 < rel.std() < 0.07


def test_scanline_hints_lie_on_few_rows():
    image = np.zeros((64, 80, 3), np.uint8)
    ref = np.full((64, 80), 10.0, np.float32)
    aug = VPPAugmentation(scanlines=1.0, lines=(8, 8))
    s = aug(sample_rng(0, 0), image, ref)
    assert s.info["sampling"] == "scanlines"
    rows = np.unique(np.nonzero(s.hints)[0])
    assert 1 <= rows.size <= 8


def test_stereo_source_and_flip():
    g = np.random.default_rng(0)
    left = g.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    disp = g.uniform(1, 5, (20, 30)).astype(np.float32)
    frames = [StereoFrame("a", left, left, disp)]
    img, d = StereoSource(frames, vertical_flip=1.0).frame(sample_rng(0, 0), 0)
    assert np.array_equal(img, left[::-1]) and np.array_equal(d, disp[::-1])


def test_bad_options_and_inputs():
    with pytest.raises(InputError, match="density"):
        VPPAugmentation(density=(0.5, 0.1))
    with pytest.raises(InputError, match="patch_sizes"):
        VPPAugmentation(patch_sizes=(4,))
    with pytest.raises(InputError, match="init"):
        VPPAugmentation(init="cubic")
    image, ref = _frame(0)
    with pytest.raises(InputError, match="larger than the frame"):
        VPPAugmentation(crop=(64, 64))(sample_rng(0, 0), image, ref)
    with pytest.raises(InputError, match="no valid ground-truth"):
        VPPAugmentation()(sample_rng(0, 0), image, np.zeros_like(ref))
