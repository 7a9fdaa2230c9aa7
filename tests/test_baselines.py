"""Tests of vpp4dc.completion.baselines: nearest and Delaunay-linear interpolation of sparse maps."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation
from vpp4dc.errors import InputError


def brute_force_nearest(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Value of the nearest valid pixel (exact squared L2; ties: first in row-major order)."""
    ys, xs = np.nonzero(valid)
    h, w = valid.shape
    yy, xx = np.mgrid[0:h, 0:w]
    d2 = (yy[..., None] - ys) ** 2 + (xx[..., None] - xs) ** 2
    return values[ys, xs][np.argmin(d2, axis=-1)]  # argmin returns the first minimum


def sparse_from(valid: np.ndarray, seed: int = 0) -> np.ndarray:
    """Distinct non-zero values at the valid pixels, 0 elsewhere."""
    rng = np.random.default_rng(seed)
    vals = rng.permutation(valid.size).astype(np.float32) + 1.5
    return np.where(valid, vals.reshape(valid.shape), 0).astype(np.float32)


def inside_hull(valid: np.ndarray) -> np.ndarray:
    """Pixels inside or on the convex hull of the valid pixels."""
    ys, xs = np.nonzero(valid)
    hull = cv2.convexHull(np.stack([xs, ys], axis=1).astype(np.int32))
    h, w = valid.shape
    return np.array(
        [[cv2.pointPolygonTest(hull, (float(x), float(y)), False) >= 0 for x in range(w)]
         for y in range(h)]
    )


masks = hnp.arrays(
    bool,
    st.tuples(st.integers(1, 24), st.integers(1, 24)),
    elements=st.booleans(),
).filter(lambda m: m.any())


# --------------------------------------------------------------------------- nearest


@settings(max_examples=200, deadline=None)
@given(masks, st.integers(0, 2**16))
def test_nearest_matches_brute_force(valid: np.ndarray, seed: int) -> None:
    sparse = sparse_from(valid, seed)
    out = nearest_interpolation(sparse)
    assert out.dtype == np.float32 and out.shape == valid.shape
    np.testing.assert_array_equal(out, brute_force_nearest(sparse, valid))


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 60), st.integers(1, 60), st.integers(1, 6), st.integers(0, 2**16))
def test_nearest_very_sparse_matches_brute_force(h: int, w: int, k: int, seed: int) -> None:
    """Few hints far apart: the configurations where distance-mask approximations fail."""
    rng = np.random.default_rng(seed)
    valid = np.zeros((h, w), bool)
    valid.flat[rng.choice(h * w, min(k, h * w), replace=False)] = True
    sparse = sparse_from(valid, seed)
    np.testing.assert_array_equal(nearest_interpolation(sparse), brute_force_nearest(sparse, valid))


def test_nearest_keeps_hints_and_ties_go_row_major() -> None:
    sparse = np.zeros((3, 5), np.float32)
    sparse[1, 0] = 7.25
    sparse[1, 4] = -3.5  # negative values are valid hints
    out = nearest_interpolation(sparse)
    assert out[1, 0] == np.float32(7.25) and out[1, 4] == np.float32(-3.5)
    np.testing.assert_array_equal(out[:, :2], 7.25)
    np.testing.assert_array_equal(out[:, 3:], -3.5)
    # Column 2 is equidistant from both: the first valid pixel in row-major order wins.
    np.testing.assert_array_equal(out[:, 2], 7.25)


def test_nearest_realistic_size_exact() -> None:
    rng = np.random.default_rng(3)
    valid = rng.random((60, 200)) < 0.02
    sparse = sparse_from(valid)
    np.testing.assert_array_equal(nearest_interpolation(sparse), brute_force_nearest(sparse, valid))


def test_nearest_nan_is_empty_and_valid_mask_allows_zero() -> None:
    sparse = np.array([[np.nan, 0.0, 4.0]], np.float32)
    np.testing.assert_array_equal(nearest_interpolation(sparse), [[4.0, 4.0, 4.0]])
    valid = np.array([[False, True, True]])
    np.testing.assert_array_equal(nearest_interpolation(sparse, valid=valid), [[0.0, 0.0, 4.0]])


def test_nearest_single_hint_and_single_pixel() -> None:
    sparse = np.zeros((4, 6), np.float32)
    sparse[2, 3] = 9.0
    np.testing.assert_array_equal(nearest_interpolation(sparse), np.full((4, 6), 9.0))
    np.testing.assert_array_equal(nearest_interpolation(np.array([[2.0]])), [[2.0]])


def test_nearest_deterministic_and_input_untouched() -> None:
    rng = np.random.default_rng(0)
    sparse = np.where(rng.random((30, 40)) < 0.1, rng.uniform(1, 9, (30, 40)), 0)
    sparse = sparse.astype(np.float32)
    s0 = sparse.copy()
    a = nearest_interpolation(sparse)
    b = nearest_interpolation(sparse)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(sparse, s0)


@pytest.mark.parametrize("fn", [nearest_interpolation, linear_interpolation])
def test_errors(fn) -> None:
    with pytest.raises(InputError, match="no valid pixel"):
        fn(np.zeros((3, 4), np.float32))
    with pytest.raises(InputError, match="no valid pixel"):
        fn(np.full((3, 4), np.nan, np.float32))
    with pytest.raises(InputError, match="expected a 2-D"):
        fn(np.ones(5, np.float32))
    with pytest.raises(InputError, match="empty"):
        fn(np.ones((0, 4), np.float32))
    with pytest.raises(InputError, match="not numeric"):
        fn(np.ones((2, 2), bool))
    with pytest.raises(InputError, match="valid: expected a boolean mask"):
        fn(np.ones((2, 2), np.float32), valid=np.ones((2, 2), np.uint8))
    with pytest.raises(InputError, match="valid has shape"):
        fn(np.ones((2, 2), np.float32), valid=np.ones((2, 3), bool))
    with pytest.raises(InputError, match="valid: marks 1 pixel"):
        fn(np.array([[np.nan, 1.0]], np.float32), valid=np.array([[True, True]]))


# --------------------------------------------------------------------------- linear


def plane(h: int, w: int, a: float = 0.37, b: float = -0.21, c: float = 40.0) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return (a * xx + b * yy + c).astype(np.float64)


def test_linear_reproduces_plane_over_whole_image() -> None:
    h, w = 57, 83
    rng = np.random.default_rng(1)
    valid = rng.random((h, w)) < 0.03
    valid[[0, 0, -1, -1], [0, -1, 0, -1]] = True  # corners: the hull is the whole image
    p = plane(h, w)
    out = linear_interpolation(np.where(valid, p, 0).astype(np.float32))
    assert out.dtype == np.float32 and out.shape == (h, w)
    np.testing.assert_allclose(out, p, atol=1e-4)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(3, 40),
    st.integers(3, 40),
    st.floats(0.01, 0.4),
    st.floats(-2, 2),
    st.floats(-2, 2),
    st.integers(0, 2**16),
)
def test_linear_reproduces_plane_inside_hull(
    h: int, w: int, density: float, a: float, b: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    valid = rng.random((h, w)) < density
    if valid.sum() < 3:
        valid.flat[rng.choice(h * w, 3, replace=False)] = True
    p = plane(h, w, a, b, 100.0)
    sparse = np.where(valid, p, 0).astype(np.float32)
    out = linear_interpolation(sparse)
    hull = inside_hull(valid)
    np.testing.assert_allclose(out[hull], p[hull], atol=1e-4)
    np.testing.assert_array_equal(out[valid], sparse[valid])
    # Outside the hull: the nearest hint's value.
    nearest = nearest_interpolation(sparse)
    np.testing.assert_array_equal(out[~hull], nearest[~hull])


def test_linear_plane_on_regular_grid_and_scan_lines() -> None:
    """Cocircular (grid) and line-structured (LiDAR-like) hints are triangulated correctly."""
    h, w = 65, 97
    p = plane(h, w)
    grid = np.zeros((h, w), bool)
    grid[::8, ::8] = True
    out = linear_interpolation(np.where(grid, p, 0).astype(np.float32))
    np.testing.assert_allclose(out, p, atol=1e-4)  # the grid spans the whole image
    rng = np.random.default_rng(2)
    lines = np.zeros((h, w), bool)
    lines[::4] = rng.random((len(range(0, h, 4)), w)) < 0.3
    out = linear_interpolation(np.where(lines, p, 0).astype(np.float32))
    hull = inside_hull(lines)
    np.testing.assert_allclose(out[hull], p[hull], atol=1e-4)


def test_linear_keeps_hints_and_stays_within_their_range() -> None:
    rng = np.random.default_rng(4)
    valid = rng.random((40, 50)) < 0.05
    sparse = np.where(valid, rng.uniform(1, 80, (40, 50)), 0).astype(np.float32)
    out = linear_interpolation(sparse)
    np.testing.assert_array_equal(out[valid], sparse[valid])
    assert out.min() >= sparse[valid].min() - 1e-4
    assert out.max() <= sparse[valid].max() + 1e-4


def test_linear_single_triangle_barycentric() -> None:
    sparse = np.zeros((5, 5), np.float32)
    sparse[0, 0], sparse[0, 4], sparse[4, 0] = 1.0, 5.0, 9.0
    out = linear_interpolation(sparse)
    # Inside the triangle the value is 1 + x + 2 y.
    for y in range(5):
        for x in range(5 - y):
            assert out[y, x] == pytest.approx(1 + x + 2 * y, abs=1e-5)
    # Outside (x + y > 4): the nearest corner's value.
    nearest = nearest_interpolation(sparse)
    assert out[4, 4] == nearest[4, 4] and out[3, 4] == nearest[3, 4]


def test_linear_collinear_hints_interpolate_along_the_segment() -> None:
    two = np.zeros((6, 7), np.float32)
    two[1, 1], two[4, 4] = 2.0, 5.0
    out = linear_interpolation(two)
    np.testing.assert_allclose([out[k, k] for k in range(1, 5)], [2, 3, 4, 5], atol=1e-6)
    off = np.ones((6, 7), bool)
    off[range(1, 5), range(1, 5)] = False
    np.testing.assert_array_equal(out[off], nearest_interpolation(two)[off])

    row = np.zeros((3, 9), np.float32)
    row[2, [0, 3, 8]] = [1.0, 4.0, 9.0]
    out = linear_interpolation(row)
    np.testing.assert_allclose(out[2], [1, 2, 3, 4, 5, 6, 7, 8, 9], atol=1e-6)
    np.testing.assert_array_equal(out[:2], nearest_interpolation(row)[:2])

    single = np.zeros((4, 4), np.float32)
    single[3, 0] = 6.0
    np.testing.assert_array_equal(linear_interpolation(single), np.full((4, 4), 6.0))


def test_linear_input_untouched_and_valid_mask() -> None:
    sparse = np.zeros((8, 8), np.float32)
    sparse[0, 0], sparse[0, 7], sparse[7, 0], sparse[7, 7] = 0.0, 7.0, 7.0, 14.0
    s0 = sparse.copy()
    valid = np.zeros((8, 8), bool)
    valid[[0, 0, 7, 7], [0, 7, 0, 7]] = True
    out = linear_interpolation(sparse, valid=valid)  # the 0-valued corner is a hint
    np.testing.assert_allclose(out, plane(8, 8, 1.0, 1.0, 0.0), atol=1e-5)
    np.testing.assert_array_equal(sparse, s0)
