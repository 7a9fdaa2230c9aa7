from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from vpp4dc.geometry.camera import Extrinsics, Intrinsics
from vpp4dc.errors import InputError
from vpp4dc.geometry.conversions import (
    depth_to_disparity,
    disparity_to_depth,
    filter_occluded_points,
    project_points,
)

positive = st.floats(min_value=1e-3, max_value=1e4, allow_nan=False, allow_infinity=False)
depths = hnp.arrays(
    np.float32,
    hnp.array_shapes(min_dims=1, max_dims=2, max_side=12),
    elements=st.one_of(
        st.floats(min_value=2.0**-10, max_value=8192.0, width=32),
        st.sampled_from([0.0, -1.0, np.nan, np.inf, -np.inf]),
    ),
)


@settings(max_examples=200, deadline=None)
@given(depth=depths, f=positive, b=positive)
def test_depth_disparity_round_trip_exact_and_invalid_stays_invalid(depth, f, b):
    valid = np.isfinite(depth) & (depth > 0)
    disp = depth_to_disparity(depth, f, b, dtype=np.float64)
    back = disparity_to_depth(disp, f, b, dtype=np.float32)
    # valid values come back bit for bit (float64 intermediate, float32 in and out)
    assert np.array_equal(back[valid], depth[valid])
    assert (disp[~valid] == 0).all() and (back[~valid] == 0).all()
    assert (disp[valid] > 0).all()


@settings(max_examples=100, deadline=None)
@given(depth=depths, f=positive, b=positive)
def test_float32_round_trip_within_one_ulp(depth, f, b):
    valid = np.isfinite(depth) & (depth > 0)
    back = disparity_to_depth(depth_to_disparity(depth, f, b), f, b)
    assert back.dtype == np.float32
    ulps = np.abs(back[valid].view(np.int32) - depth[valid].view(np.int32))
    assert (ulps <= 1).all()


def test_disparity_formula():
    d = depth_to_disparity(np.array([2.0, 0.0, 10.0]), focal=700.0, baseline=0.5)
    np.testing.assert_allclose(d, [175.0, 0.0, 35.0])


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf])
def test_bad_focal_and_baseline(bad):
    with pytest.raises(InputError, match="focal"):
        depth_to_disparity(np.ones(3), bad, 1.0)
    with pytest.raises(InputError, match="baseline"):
        disparity_to_depth(np.ones(3), 1.0, bad)


def test_project_points_nearest_wins_and_drops_behind_and_outside():
    K = Intrinsics(fx=100, fy=100, cx=10, cy=5)
    pts = np.array(
        [
            [0.0, 0.0, 2.0],  # -> (10, 5)
            [0.0, 0.0, 1.0],  # same pixel, nearer: wins
            [0.1, 0.05, 1.0],  # -> (20, 10): outside a 20x10 image
            [0.0, 0.0, -1.0],  # behind
            [np.nan, 0.0, 1.0],  # non-finite
            [-0.05, -0.025, 0.5],  # -> (0, 0)
        ]
    )
    depth = project_points(pts, K, (10, 20))
    assert depth[5, 10] == 1.0
    assert depth[0, 0] == 0.5
    assert (depth > 0).sum() == 2


def test_project_points_applies_extrinsics():
    K = Intrinsics(fx=100, fy=100, cx=10, cy=5)
    # sensor frame shifted 1 m behind the camera along z
    extr = Extrinsics(R=np.eye(3), T=[0.0, 0.0, 1.0])
    depth = project_points(np.array([[0.0, 0.0, 1.0, 7.0]]), K, (10, 20), extr)
    assert depth[5, 10] == pytest.approx(2.0)
    # a rotation of 180 degrees about y puts the point behind the camera
    flip = Extrinsics(R=np.diag([-1.0, 1.0, -1.0]), T=np.zeros(3))
    assert project_points(np.array([[0.0, 0.0, 1.0]]), K, (10, 20), flip).max() == 0


def test_project_points_bad_shape():
    with pytest.raises(InputError, match="points"):
        project_points(np.zeros((4, 2)), Intrinsics(1, 1, 0, 0), (4, 4))


def test_filter_occluded_points():
    d = np.zeros((9, 9), np.float32)
    d[4, 4] = 20.0  # far point between near ones: dropped
    d[4, 3] = 5.0
    d[8, 8] = 30.0  # isolated far point: kept
    out = filter_occluded_points(d, window=7, threshold=1.0)
    assert out[4, 4] == 0 and out[4, 3] == 5.0 and out[8, 8] == 30.0
    assert d[4, 4] == 20.0  # input untouched
    # a larger threshold keeps it
    assert filter_occluded_points(d, window=7, threshold=20.0)[4, 4] == 20.0
    # a window that does not reach the near point keeps it
    d2 = d.copy()
    d2[4, 3] = 0
    d2[4, 0] = 5.0
    assert filter_occluded_points(d2, window=3, threshold=1.0)[4, 4] == 20.0


@pytest.mark.parametrize("window", [0, 2, -3])
def test_filter_occluded_bad_window(window):
    with pytest.raises(InputError, match="window"):
        filter_occluded_points(np.zeros((3, 3), np.float32), window=window)


def test_intrinsics_validation_and_helpers():
    K = Intrinsics.from_matrix([[700, 0, 600], [0, 710, 180], [0, 0, 1]])
    assert (K.fx, K.fy, K.cx, K.cy) == (700, 710, 600, 180)
    assert K.transposed() == Intrinsics(710, 700, 180, 600)
    assert K.cropped(left=13, top=23).cx == 587
    np.testing.assert_allclose(K.matrix, [[700, 0, 600], [0, 710, 180], [0, 0, 1]])
    with pytest.raises(InputError, match="fx"):
        Intrinsics(fx=0, fy=1, cx=0, cy=0)
    with pytest.raises(InputError, match="3x3"):
        Intrinsics.from_matrix(np.eye(4))
    with pytest.raises(InputError, match="skew"):
        Intrinsics.from_matrix([[1, 0.5, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(InputError, match="rotation"):
        Extrinsics(R=2 * np.eye(3), T=np.zeros(3))


# --------------------------------------------------------------------------- the validity rule, tiny and huge values


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_tiny_huge_zero_and_non_finite_give_the_invalid_value_never_inf(dtype):
    f, b = 700.0, 0.5  # bf = 350
    values = np.array([1e-40, 1e-320, 3e38, 1e300, 0.0, -2.0, np.nan, np.inf, -np.inf, 175.0], dtype=np.float64)
    for invalid in (0.0, np.nan):
        out = disparity_to_depth(values, f, b, dtype=dtype, invalid=invalid)
        assert out.dtype == dtype and not np.isinf(out).any()
        expect_valid = np.zeros(values.size, bool)
        expect_valid[-1] = True  # 175 px -> 2 m
        if dtype == np.float32:
            expect_valid[2] = True  # 3e38 px -> 1.17e-36 m: tiny but a finite float32 > 0
        else:
            expect_valid[[0, 2, 3]] = True  # float64 holds 3.5e42 m, 1.17e-36 m and 3.5e-298 m
        assert np.array_equal(np.isfinite(out) & (out > 0), expect_valid), out
        bad = out[~expect_valid]
        assert (np.isnan(bad).all() if np.isnan(invalid) else (bad == 0).all())
        assert out[-1] == pytest.approx(2.0)


def test_invalid_must_be_zero_or_nan():
    with pytest.raises(InputError, match="invalid: must be 0 or NaN"):
        depth_to_disparity(np.ones(3), 1.0, 1.0, invalid=-1.0)


@settings(max_examples=200, deadline=None)
@given(values=hnp.arrays(np.float32, hnp.array_shapes(min_dims=1, max_dims=2, max_side=10),
                         elements=st.floats(width=32, allow_nan=True, allow_infinity=True)),
       f=positive, b=positive)
def test_rig_conversions_delegate_and_are_nan_or_positive_finite(values, f, b):
    from vpp4dc.geometry.rig import VirtualRig

    rig = VirtualRig(Intrinsics(fx=f, fy=2 * f, cx=0.0, cy=0.0), baseline=b)
    for method, fn in ((rig.disparity_to_depth, disparity_to_depth), (rig.depth_to_disparity, depth_to_disparity)):
        out = method(values, invalid=np.nan)
        assert np.array_equal(out, fn(values, f, b, invalid=np.nan), equal_nan=True)  # horizontal rig: fx
        assert not np.isinf(out).any()
        ok = ~np.isnan(out)
        assert (out[ok] > 0).all()
        assert (np.isfinite(values[ok]) & (values[ok] > 0)).all()  # only valid inputs give a value
    vertical = VirtualRig(rig.intrinsics, baseline=b, direction="below")
    assert np.array_equal(vertical.disparity_to_depth(values), disparity_to_depth(values, 2 * f, b))  # fy
