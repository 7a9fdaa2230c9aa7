"""Tests for vpp4dc.visualize: shapes, dtypes, black invalid pixels and monotonic colouring."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vpp4dc.errors import InputError
from vpp4dc.visualize import (
    COLORMAPS,
    colorize_depth,
    colorize_disparity,
    colorize_error,
    side_by_side,
)


def _lut(cmap: str) -> np.ndarray:
    """OpenCV's colour map as a (256, 3) RGB table, built independently of the module."""
    ramp = np.arange(256, dtype=np.uint8).reshape(256, 1)
    return cv2.applyColorMap(ramp, COLORMAPS[cmap])[:, 0, ::-1].astype(int)


def _lut_index(rgb: np.ndarray, cmap: str) -> np.ndarray:
    """Index into the colour map of every pixel of ``rgb`` (which must be an exact LUT colour)."""
    lut = _lut(cmap)
    flat = rgb.reshape(-1, 3).astype(int)
    dist = np.abs(flat[:, None, :] - lut[None, :, :]).sum(axis=2)
    idx = dist.argmin(axis=1)
    assert np.all(dist[np.arange(len(flat)), idx] == 0), "colour not in the colour map"
    return idx.reshape(rgb.shape[:-1])


def _is_black(rgb: np.ndarray) -> np.ndarray:
    return np.all(rgb == 0, axis=-1)


# --------------------------------------------------------------------------- colorize_depth


def test_colorize_depth_shape_dtype_and_invalid_black():
    rng = np.random.default_rng(0)
    depth = rng.uniform(1, 50, size=(13, 17)).astype(np.float32)
    depth[0, :] = 0
    depth[1, :3] = np.nan
    depth[2, 0] = np.inf
    depth[2, 1] = -4.0
    depth_before = depth.copy()
    out = colorize_depth(depth)
    assert out.shape == (13, 17, 3) and out.dtype == np.uint8
    invalid = ~(np.isfinite(depth) & (depth > 0))
    assert np.all(_is_black(out)[invalid])
    assert not np.any(_is_black(out)[~invalid])  # turbo never produces pure black
    assert np.array_equal(depth, depth_before, equal_nan=True)


@pytest.mark.parametrize("cmap", ["turbo", "viridis", "jet", "inferno", "magma"])
def test_colorize_depth_is_monotonic_near_is_warm(cmap):
    depth = np.linspace(1.0, 20.0, 64, dtype=np.float32).reshape(1, 64)
    out = colorize_depth(depth, vmin=1.0, vmax=20.0, cmap=cmap)
    idx = _lut_index(out, cmap)[0]
    assert idx[0] == 255 and idx[-1] == 0  # nearest = warm end, farthest = cold end
    assert np.all(np.diff(idx) <= 0)
    assert len(np.unique(idx)) > 30


def test_colorize_depth_is_linear_in_inverse_depth():
    depth = np.array([[1.0, 2.0, 4.0, 8.0]], dtype=np.float32)
    idx = _lut_index(colorize_depth(depth, vmin=1.0, vmax=8.0), "turbo")[0]
    t = (1 / depth[0] - 1 / 8.0) / (1 / 1.0 - 1 / 8.0)
    assert idx.tolist() == np.rint(t * 255).astype(int).tolist()  # 255, 109, 36, 0


def test_colorize_depth_default_range_is_robust_to_outliers():
    depth = np.linspace(2.0, 10.0, 1000, dtype=np.float32).reshape(20, 50)
    depth[0, 0] = 0.01  # absurdly near outlier
    depth[0, 1] = 1e4  # absurdly far outlier
    idx = _lut_index(colorize_depth(depth), "turbo")
    # Without percentiles the outliers would squeeze everything else into a few colours.
    assert len(np.unique(idx)) > 150
    assert idx[0, 0] == 255 and idx[0, 1] == 0  # outliers saturate


def test_colorize_depth_saturates_outside_range():
    depth = np.array([[0.5, 1.0, 50.0, 100.0]], dtype=np.float32)
    idx = _lut_index(colorize_depth(depth, vmin=1.0, vmax=50.0), "turbo")[0]
    assert idx.tolist() == [255, 255, 0, 0]


def test_colorize_depth_all_invalid_and_constant():
    assert np.all(colorize_depth(np.zeros((3, 4))) == 0)
    assert np.all(colorize_depth(np.full((3, 4), np.nan)) == 0)
    const = colorize_depth(np.full((3, 4), 7.0))
    assert not np.any(_is_black(const)) and len(np.unique(const.reshape(-1, 3), axis=0)) == 1


def test_colorize_depth_accepts_h_w_1_and_integer():
    out = colorize_depth(np.arange(1, 13, dtype=np.uint16).reshape(3, 4, 1))
    assert out.shape == (3, 4, 3)
    idx = _lut_index(out, "turbo").ravel()
    assert np.all(np.diff(idx) <= 0) and idx[0] > idx[-1]


def test_colorize_depth_errors():
    with pytest.raises(InputError, match="cmap"):
        colorize_depth(np.ones((2, 2)), cmap="rainbow-unicorn")
    with pytest.raises(InputError, match="vmin"):
        colorize_depth(np.ones((2, 2)), vmin=5.0, vmax=2.0)
    with pytest.raises(InputError, match="vmin"):
        colorize_depth(np.ones((2, 2)), vmin=-1.0)
    with pytest.raises(InputError, match="vmax"):
        colorize_depth(np.ones((2, 2)), vmax=float("nan"))
    with pytest.raises(InputError, match="shape"):
        colorize_depth(np.ones((2, 2, 3)))
    with pytest.raises(InputError, match="dtype"):
        colorize_depth(np.ones((2, 2), dtype=bool))


@settings(max_examples=50, deadline=None)
@given(
    a=st.floats(0.1, 100.0),
    b=st.floats(0.1, 100.0),
    cmap=st.sampled_from(["turbo", "jet", "magma"]),
)
def test_property_nearer_is_never_colder(a, b, cmap):
    depth = np.array([[a, b, 0.2, 90.0]])
    idx = _lut_index(colorize_depth(depth, vmin=0.2, vmax=90.0, cmap=cmap), cmap)[0]
    if a < b:
        assert idx[0] >= idx[1]
    elif a > b:
        assert idx[0] <= idx[1]
    else:
        assert idx[0] == idx[1]


# --------------------------------------------------------------------------- colorize_disparity


def test_colorize_disparity_monotonic_and_nan_black():
    disp = np.linspace(0.0, 64.0, 65, dtype=np.float32).reshape(5, 13)
    disp[4, 12] = np.nan
    out = colorize_disparity(disp, vmax=64.0)
    assert out.shape == (5, 13, 3) and out.dtype == np.uint8
    assert _is_black(out)[4, 12] and _is_black(out).sum() == 1
    idx = _lut_index(out.reshape(1, -1, 3)[:, :64], "turbo")[0]
    assert idx[0] == 0  # zero disparity is valid: coldest colour, not black
    assert np.all(np.diff(idx) >= 0)
    assert idx.tolist() == np.rint(np.arange(64) / 64 * 255).astype(int).tolist()


def test_colorize_disparity_default_vmax_and_errors():
    disp = np.arange(100, dtype=np.float32).reshape(10, 10)
    idx = _lut_index(colorize_disparity(disp, cmap="viridis"), "viridis")
    assert idx.ravel()[-1] == 255 and idx.ravel()[0] == 0
    assert np.all(colorize_disparity(np.full((2, 2), np.nan)) == 0)
    assert not np.any(_is_black(colorize_disparity(np.zeros((2, 2)))))
    with pytest.raises(InputError, match="vmax"):
        colorize_disparity(disp, vmax=0)
    with pytest.raises(InputError, match="cmap"):
        colorize_disparity(disp, cmap="nope")


# --------------------------------------------------------------------------- colorize_error


def test_colorize_error_green_to_red_and_gt_invalid_black():
    gt = np.full((1, 6), 10.0)
    pred = gt + np.array([[0.0, 0.5, 1.0, 1.5, 2.0, 5.0]])
    gt[0, 5] = 0.0  # no ground truth here
    out = colorize_error(pred, gt, max_error=2.0)
    assert out.shape == (1, 6, 3) and out.dtype == np.uint8
    assert out[0, 0].tolist() == [0, 255, 0]  # no error: green
    assert out[0, 2].tolist() == [255, 255, 0]  # half of max: yellow
    assert out[0, 4].tolist() == [255, 0, 0]  # max error: red
    assert out[0, 5].tolist() == [0, 0, 0]
    red, green = out[0, :5, 0].astype(int), out[0, :5, 1].astype(int)
    assert np.all(np.diff(red) >= 0) and np.all(np.diff(green) <= 0)
    assert np.all(out[0, :5, 2] == 0)


def test_colorize_error_nan_gt_black_missing_pred_white_and_symmetric():
    gt = np.array([[np.nan, 5.0, 5.0, 5.0]])
    pred = np.array([[5.0, np.nan, 4.0, 6.0]])
    gt_before, pred_before = gt.copy(), pred.copy()
    out = colorize_error(pred, gt, max_error=1.0)
    assert out[0, 0].tolist() == [0, 0, 0]
    assert out[0, 1].tolist() == [255, 255, 255]
    assert out[0, 2].tolist() == out[0, 3].tolist() == [255, 0, 0]  # |error| both ways
    assert np.array_equal(gt, gt_before, equal_nan=True)
    assert np.array_equal(pred, pred_before, equal_nan=True)


def test_colorize_error_default_max_and_cmap():
    gt = np.full((10, 10), 3.0)
    pred = gt + np.linspace(0, 1, 100).reshape(10, 10)
    out = colorize_error(pred, gt)
    assert out[0, 0].tolist() == [0, 255, 0] and out[-1, -1].tolist() == [255, 0, 0]
    perfect = colorize_error(gt, gt)
    assert np.all(perfect.reshape(-1, 3) == [0, 255, 0])
    idx = _lut_index(colorize_error(pred, gt, cmap="turbo"), "turbo").ravel()
    assert np.all(np.diff(idx) >= 0) and idx[0] == 0 and idx[-1] == 255


def test_colorize_error_errors():
    with pytest.raises(InputError, match="shape"):
        colorize_error(np.ones((2, 3)), np.ones((3, 2)))
    with pytest.raises(InputError, match="max_error"):
        colorize_error(np.ones((2, 2)), np.ones((2, 2)), max_error=-1)
    with pytest.raises(InputError, match="cmap"):
        colorize_error(np.ones((2, 2)), np.ones((2, 2)), cmap="nope")


# --------------------------------------------------------------------------- side_by_side


def test_side_by_side_resizes_heights_and_keeps_aspect():
    a = np.full((20, 30, 3), 10, dtype=np.uint8)
    b = np.full((10, 5, 3), 200, dtype=np.uint8)
    c = np.full((20, 7), 99, dtype=np.uint8)  # grey becomes 3 channels
    out = side_by_side([a, b, c])
    assert out.dtype == np.uint8 and out.shape == (20, 30 + 10 + 7, 3)
    assert np.all(out[:, :30] == 10) and np.all(out[:, 30:40] == 200) and np.all(out[:, 40:] == 99)


def test_side_by_side_labels_draw_text_without_touching_inputs():
    a = np.full((60, 80, 3), 128, dtype=np.uint8)
    b = np.full((60, 80, 3), 128, dtype=np.uint8)
    a_before = a.copy()
    plain = side_by_side([a, b])
    labelled = side_by_side([a, b], labels=["rgb", None])
    assert labelled.shape == plain.shape == (60, 160, 3)
    left_changed = np.any(labelled[:, :80] != plain[:, :80])
    assert left_changed  # the label was drawn
    assert np.array_equal(labelled[:, 80:], plain[:, 80:])  # None draws nothing
    assert labelled[:, :80].max() > 200  # light text ...
    assert labelled[:, :80].min() == 0  # ... on a black box
    assert np.array_equal(labelled[40:, :80], plain[40:, :80])  # only the top-left corner
    assert np.array_equal(a, a_before)


def test_side_by_side_errors():
    img = np.zeros((4, 4, 3), dtype=np.uint8)
    with pytest.raises(InputError, match="at least one"):
        side_by_side([])
    with pytest.raises(InputError, match=r"images\[1\].*dtype"):
        side_by_side([img, img.astype(np.float32)])
    with pytest.raises(InputError, match="labels"):
        side_by_side([img, img], labels=["one"])
    with pytest.raises(InputError, match="shape"):
        side_by_side([np.zeros((4, 4, 2), dtype=np.uint8)])


def test_side_by_side_composes_with_colorizers():
    depth = np.linspace(1, 10, 48, dtype=np.float32).reshape(6, 8)
    rgb = np.zeros((12, 16, 3), dtype=np.uint8)
    out = side_by_side([rgb, colorize_depth(depth), colorize_disparity(1 / depth)])
    assert out.shape == (12, 16 + 16 + 16, 3)


def test_a_flat_scene_range_vmin_equal_vmax_is_painted_not_refused() -> None:
    # eval passes the ground truth's 2nd / 98th percentiles: a wall facing the camera gives equal ones
    depth = np.full((4, 5), 11.0)
    depth[0, 0] = 0.0
    out = colorize_depth(depth, vmin=11.0, vmax=11.0)
    assert out.shape == (4, 5, 3)
    assert (out[0, 0] == 0).all()
    assert (out[1:] == out[1, 1]).all() and out[1, 1].any()
