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
