"""Tests of vpp4dc.completion.fusion: confidence-aware fusion of matcher depth with interpolated hints."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation
from vpp4dc.errors import InputError
from vpp4dc.completion.fusion import Fusion, confidence, distance_to_hints, fuse

H, W = 40, 50


def plane() -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    return (5.0 + 0.05 * xx + 0.02 * yy).astype(np.float32)


def hints(step: int = 8) -> np.ndarray:
    s = np.zeros((H, W), np.float32)
    s[2::step, 3::step] = plane()[2::step, 3::step]
    return s


def matcher(offset: float = 0.5) -> np.ndarray:
    """A matcher depth that is the plane + offset, with a NaN hole block."""
    m = plane() + np.float32(offset)
    m[20:30, 20:35] = np.nan
    return m


def test_nan_pixels_take_the_interpolation() -> None:
    s, m = hints(), matcher()
    lin = linear_interpolation(s)
    out = fuse(m, s, radius=math.inf)
    hole = np.isnan(m) & (s == 0)
    np.testing.assert_array_equal(out[hole], lin[hole])
    # a plane is reproduced by linear interpolation inside the hull: the hole is filled exactly
    inner = hole.copy()
    inner[:, :3] = inner[:, 43:] = False
    np.testing.assert_allclose(out[inner], plane()[inner], atol=1e-4)


def test_nearest_method_fills_from_nearest() -> None:
    s, m = hints(), matcher()
    out = fuse(m, s, method="nearest", radius=math.inf)
    hole = np.isnan(m) & (s == 0)
    np.testing.assert_array_equal(out[hole], nearest_interpolation(s)[hole])


def test_matcher_kept_near_hints_and_interpolation_far() -> None:
    s, m = hints(), matcher()
    lin = linear_interpolation(s)
    out = fuse(m, s, radius=2.0)
    d = distance_to_hints(s)
    near = (d <= 2.0) & (d > 0) & np.isfinite(m)
    far = d > 2.0
    assert near.any() and far.any()
    np.testing.assert_array_equal(out[near], m[near])
    np.testing.assert_array_equal(out[far], lin[far])


def test_hints_kept_exactly_unless_disabled() -> None:
    s, m = hints(), matcher(offset=1.0)
    on = s > 0
    np.testing.assert_array_equal(fuse(m, s)[on], s[on])
    loose = fuse(m, s, keep_hints=False)
    seen = on & np.isfinite(m)
    assert seen.any() and (on & np.isnan(m)).any()
    np.testing.assert_allclose(loose[seen], m[seen])  # the matcher's value, not the hint
    np.testing.assert_allclose(loose[on & np.isnan(m)], s[on & np.isnan(m)])  # interpolation = hint


def test_falloff_blends_linearly() -> None:
    s = np.zeros((H, W), np.float32)
    s[20, 10] = 4.0
    m = np.full((H, W), 6.0, np.float32)  # interpolation of one hint is 4 everywhere
    out = fuse(m, s, radius=2.0, falloff=4.0)
    assert out[20, 12] == pytest.approx(6.0)  # distance 2: full matcher weight
    assert out[20, 14] == pytest.approx(5.0)  # distance 4: half way
    assert out[20, 16] == pytest.approx(4.0)  # distance 6: interpolation
    w = confidence(m, s, radius=2.0, falloff=4.0)
    assert w[20, 14] == pytest.approx(0.5) and w.min() >= 0 and w.max() <= 1


def test_valid_mask_and_disagreement_drop_the_matcher() -> None:
    s, m = hints(), matcher(offset=0.0)
    m[5:10, 5:10] = 50.0  # a gross matcher error
    lin = linear_interpolation(s)
    out = fuse(m, s, radius=math.inf, max_rel_diff=0.1)
    blk = (slice(5, 10), slice(5, 10))
    np.testing.assert_array_equal(out[blk][s[blk] == 0], lin[blk][s[blk] == 0])
    valid = np.ones((H, W), bool)
    valid[:, :10] = False
    out2 = fuse(m, s, radius=math.inf, valid=valid)
    sel = ~valid & (s == 0)
    np.testing.assert_array_equal(out2[sel], lin[sel])


def test_radius_zero_is_the_interpolation() -> None:
    s, m = hints(), matcher()
    np.testing.assert_array_equal(fuse(m, s, radius=0.0), linear_interpolation(s))


def test_deterministic_inputs_untouched_and_dtype() -> None:
    s, m = hints(), matcher()
    s0, m0 = s.copy(), m.copy()
    a = fuse(m, s, radius=3.0, falloff=2.0)
    b = fuse(m, s, radius=3.0, falloff=2.0)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(s, s0)
    np.testing.assert_array_equal(m, m0)  # NaN positions equal too
    assert a.dtype == np.float32 and a.shape == (H, W) and np.isfinite(a).all() and (a > 0).all()
    np.testing.assert_array_equal(Fusion(radius=3.0, falloff=2.0)(m, s), a)


def test_precomputed_interpolation_is_used() -> None:
    s, m = hints(), matcher()
    fake = np.full((H, W), 7.0, np.float32)
    out = fuse(m, s, radius=math.inf, interpolated=fake)
    hole = np.isnan(m) & (s == 0)
    assert (out[hole] == 7.0).all()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "cubic"}, "method"),
        ({"radius": -1}, "radius"),
        ({"radius": float("nan")}, "radius"),
        ({"falloff": math.inf}, "falloff"),
        ({"max_rel_diff": -0.1}, "max_rel_diff"),
        ({"valid": np.ones((H, W), np.uint8)}, "valid"),
        ({"interpolated": np.ones((3, 3), np.float32)}, "interpolated"),
    ],
)
def test_bad_options(kwargs: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        fuse(matcher(), hints(), **kwargs)


def test_bad_inputs() -> None:
    s, m = hints(), matcher()
    with pytest.raises(InputError, match="shape"):
        fuse(m[:-1], s)
    with pytest.raises(InputError, match="2-D"):
        fuse(m[None], s)
    with pytest.raises(InputError, match="no hint"):
        fuse(m, np.zeros_like(s))
    bad = s.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        fuse(m, bad)
    inf = m.copy()
    inf[0, 0] = np.inf
    with pytest.raises(InputError, match="inf"):
        fuse(inf, s)
    neg = s.copy()
    neg[1, 1] = -2
    with pytest.raises(InputError, match="negative"):
        fuse(m, neg)
    with pytest.raises(InputError, match="numeric"):
        fuse(m.astype(bool), s)
    with pytest.raises(InputError, match="method"):
        Fusion(method="cubic")
    with pytest.raises(InputError, match="radius"):
        Fusion(radius=-3)


def test_default_rule_only_fills_holes() -> None:
    s, m = hints(), matcher()
    out = fuse(m, s)
    np.testing.assert_array_equal(out, fuse(m, s, radius=math.inf))
    seen = np.isfinite(m) & (s == 0)
    np.testing.assert_array_equal(out[seen], m[seen])
