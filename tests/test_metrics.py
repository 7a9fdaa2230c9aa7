"""Tests of vpp4dc.evaluation.metrics: hand-computed values, masks, caps, coverage and errors."""

from __future__ import annotations

import math

import attrs
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vpp4dc.errors import InputError
from vpp4dc.evaluation.metrics import DepthMetrics, DisparityMetrics, depth_metrics, disparity_metrics

NAN = np.nan


def f32(rows) -> np.ndarray:
    return np.array(rows, dtype=np.float32)


# --------------------------------------------------------------------------- depth: values


def test_depth_known_values() -> None:
    # Evaluated: gt 1, 5, 3 (gt 0 is no ground truth). pred NaN at gt 3 -> coverage 2/3.
    # Errors over (pred 2, gt 1) and (pred 2, gt 5): +1 m and -3 m.
    pred = f32([[2, 2], [NAN, 10]])
    gt = f32([[1, 5], [3, 0]])
    m = depth_metrics(pred, gt)
    assert m.n == 3
    assert m.coverage == pytest.approx(2 / 3)
    assert m.mae == pytest.approx(2.0)
    assert m.rmse == pytest.approx(math.sqrt(5.0))
    # Inverse depth: 1/2 - 1/1 = -0.5 /m = -500 /km; 1/2 - 1/5 = 0.3 /m = 300 /km.
    assert m.imae == pytest.approx(400.0)
    assert m.irmse == pytest.approx(math.sqrt((500.0**2 + 300.0**2) / 2))
    assert m.rel == pytest.approx((1 / 1 + 3 / 5) / 2)


def test_depth_perfect_prediction() -> None:
    gt = np.random.default_rng(0).uniform(1, 80, (7, 9)).astype(np.float32)
    m = depth_metrics(gt.copy(), gt)
    assert (m.mae, m.rmse, m.imae, m.irmse, m.rel) == (0.0, 0.0, 0.0, 0.0, 0.0)
    assert m.n == 63 and m.coverage == 1.0


def test_depth_accepts_float64_and_any_shape() -> None:
    gt = np.array([1.0, 2.0, 4.0])
    pred = np.array([1.5, 2.0, 3.0])
    m = depth_metrics(pred, gt)
    assert m.mae == pytest.approx(0.5) and m.n == 3


def test_depth_invalid_predictions_lower_coverage_only() -> None:
    gt = f32([2, 2, 2, 2, 2])
    pred = f32([3, NAN, 0, -1, np.inf])  # only the first is a prediction
    m = depth_metrics(pred, gt)
    assert m.n == 5
    assert m.coverage == pytest.approx(0.2)
    assert m.mae == pytest.approx(1.0) and m.rmse == pytest.approx(1.0)


def test_depth_no_prediction_gives_nan_errors() -> None:
    m = depth_metrics(f32([NAN, 0]), f32([1, 2]))
    assert m.n == 2 and m.coverage == 0.0
    assert all(math.isnan(v) for v in (m.mae, m.rmse, m.imae, m.irmse, m.rel))


def test_depth_gt_nan_inf_are_not_evaluated() -> None:
    m = depth_metrics(f32([1, 1, 1, 1]), f32([2, NAN, np.inf, -3]))
    assert m.n == 1 and m.mae == pytest.approx(1.0)


def test_depth_mask() -> None:
    pred = f32([[2, 2], [NAN, 10]])
    gt = f32([[1, 5], [3, 4]])
    mask = np.array([[False, True], [True, True]])
    m = depth_metrics(pred, gt, mask=mask)
    # Evaluated: gt 5 (pred 2), gt 3 (no pred), gt 4 (pred 10).
    assert m.n == 3
    assert m.coverage == pytest.approx(2 / 3)
    assert m.mae == pytest.approx((3 + 6) / 2)
    assert m.rmse == pytest.approx(math.sqrt((9 + 36) / 2))


def test_depth_caps_select_gt_and_clip_pred() -> None:
    gt = f32([1, 5, 3, 8])
    pred = f32([2, 2, 6, 7])
    # gt 1 and 8 are outside [2, 6]; pred 2 and 6 are inside, unchanged: errors -3, +3.
    m = depth_metrics(pred, gt, min_depth=2, max_depth=6)
    assert m.n == 2 and m.mae == pytest.approx(3.0)
    # max 5.5: pred 6 is clipped to 5.5, error +2.5 instead of +3.
    m = depth_metrics(pred, gt, min_depth=2, max_depth=5.5)
    assert m.n == 2 and m.mae == pytest.approx((3 + 2.5) / 2)
    # min only: pred 0.5 clipped up to 2 for gt 3 -> error -1.
    m = depth_metrics(f32([0.5, 9]), f32([3, 9]), min_depth=2)
    assert m.n == 2 and m.mae == pytest.approx(0.5)
    # max only.
    m = depth_metrics(f32([100, 9]), f32([10, 9]), max_depth=20)
    assert m.mae == pytest.approx(5.0)


def test_depth_caps_do_not_revive_missing_predictions() -> None:
    m = depth_metrics(f32([0, NAN, 4]), f32([3, 3, 3]), min_depth=1, max_depth=10)
    assert m.coverage == pytest.approx(1 / 3) and m.mae == pytest.approx(1.0)


def test_depth_caps_are_inclusive() -> None:
    m = depth_metrics(f32([1, 1]), f32([2, 6]), min_depth=2, max_depth=6)
    assert m.n == 2


def test_depth_as_dict_and_frozen() -> None:
    m = depth_metrics(f32([2, 2]), f32([1, 5]))
    d = m.as_dict()
    assert list(d) == ["mae", "rmse", "imae", "irmse", "rel", "n", "coverage"]
    assert d["mae"] == m.mae and d["n"] == 2 and isinstance(d["n"], int)
    assert all(isinstance(v, float) for k, v in d.items() if k != "n")
    with pytest.raises(attrs.exceptions.FrozenInstanceError):
        m.mae = 0.0  # type: ignore[misc]
    assert isinstance(m, DepthMetrics)


@settings(max_examples=50, deadline=None)
@given(
    st.floats(min_value=0.5, max_value=100.0),
    st.floats(min_value=-0.5, max_value=0.5),
    st.integers(min_value=1, max_value=30),
)
def test_depth_relative_error_of_scaled_prediction(depth: float, eps: float, n: int) -> None:
    gt = np.full(n, depth, np.float64)
    m = depth_metrics(gt * (1 + eps), gt)
    assert m.rel == pytest.approx(abs(eps), abs=1e-9)
    assert m.mae == pytest.approx(abs(eps) * depth, rel=1e-9, abs=1e-9)
    assert m.imae == pytest.approx(1000 * abs(1 / (depth * (1 + eps)) - 1 / depth), rel=1e-6)


# --------------------------------------------------------------------------- depth: errors


def test_depth_shape_mismatch() -> None:
    with pytest.raises(InputError, match=r"pred has shape \(2, 2\) but gt has shape \(2, 3\)"):
        depth_metrics(np.ones((2, 2), np.float32), np.ones((2, 3), np.float32))


@pytest.mark.parametrize("bad", ["pred", "gt"])
def test_depth_non_float(bad: str) -> None:
    ints = np.ones((2, 2), np.uint16)
    floats = np.ones((2, 2), np.float32)
    args = (ints, floats) if bad == "pred" else (floats, ints)
    with pytest.raises(InputError, match=rf"^{bad}: expected a float array, got dtype uint16"):
        depth_metrics(*args)


def test_depth_bool_is_not_float() -> None:
    with pytest.raises(InputError, match="gt: expected a float array"):
        depth_metrics(np.ones(2, np.float32), np.ones(2, bool))


def test_depth_empty() -> None:
    with pytest.raises(InputError, match="empty"):
        depth_metrics(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32))


def test_depth_no_valid_gt() -> None:
    with pytest.raises(InputError, match="gt: no pixel holds a finite depth > 0"):
        depth_metrics(f32([1, 2]), f32([0, NAN]))


def test_depth_mask_selects_nothing() -> None:
    with pytest.raises(InputError, match="mask: selects no pixel with valid gt"):
        depth_metrics(f32([1, 2]), f32([1, 0]), mask=np.array([False, True]))


def test_depth_caps_exclude_everything() -> None:
    with pytest.raises(InputError, match=r"within \[10, 20\] m"):
        depth_metrics(f32([1, 2]), f32([1, 2]), min_depth=10, max_depth=20)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"min_depth": -1}, "min_depth"),
        ({"max_depth": float("nan")}, "max_depth"),
        ({"max_depth": "far"}, "max_depth"),
        ({"min_depth": 5, "max_depth": 5}, "greater than min_depth"),
    ],
)
def test_depth_bad_caps(kwargs: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        depth_metrics(f32([1, 2]), f32([1, 2]), **kwargs)


def test_depth_bad_mask() -> None:
    with pytest.raises(InputError, match="mask: expected a boolean array"):
        depth_metrics(f32([1, 2]), f32([1, 2]), mask=np.array([1, 0]))
    with pytest.raises(InputError, match="mask has shape"):
        depth_metrics(f32([1, 2]), f32([1, 2]), mask=np.array([True]))


def test_inputs_not_modified() -> None:
    pred = f32([[0.5, NAN], [100, 3]])
    gt = f32([[1, 2], [3, 0]])
    p0, g0 = pred.copy(), gt.copy()
    depth_metrics(pred, gt, min_depth=1, max_depth=10)
    disparity_metrics(pred, gt)
    np.testing.assert_array_equal(pred, p0)
    np.testing.assert_array_equal(gt, g0)


# --------------------------------------------------------------------------- disparity


def test_disparity_known_values() -> None:
    gt = f32([10, 10, 10, 10, 10, 0])
    pred = f32([10.5, 8.5, 12.5, 6.5, NAN, 3])  # errors 0.5, 1.5, 2.5, 3.5, none
    m = disparity_metrics(pred, gt)
    assert m.n == 5 and m.coverage == pytest.approx(0.8)
    assert m.epe == pytest.approx(2.0)
    assert m.rmse == pytest.approx(math.sqrt((0.25 + 2.25 + 6.25 + 12.25) / 4))
    assert (m.bad1, m.bad2, m.bad3) == pytest.approx((75.0, 50.0, 25.0))
    assert isinstance(m, DisparityMetrics)
    assert list(m.as_dict()) == ["epe", "rmse", "bad1", "bad2", "bad3", "n", "coverage"]


def test_disparity_thresholds_are_strict() -> None:
    m = disparity_metrics(f32([11, 12, 13]), f32([10, 10, 10]))
    assert (m.bad1, m.bad2, m.bad3) == pytest.approx((200 / 3, 100 / 3, 0.0))


def test_disparity_zero_prediction_is_an_estimate() -> None:
    m = disparity_metrics(f32([0, -1]), f32([2, 2]))
    assert m.coverage == pytest.approx(0.5) and m.epe == pytest.approx(2.0)


def test_disparity_mask_and_no_estimate() -> None:
    gt = f32([1, 2, 3])
    m = disparity_metrics(f32([1, 5, NAN]), gt, mask=np.array([True, False, True]))
    assert m.n == 2 and m.coverage == pytest.approx(0.5) and m.epe == 0.0
    m = disparity_metrics(f32([NAN, NAN, NAN]), gt)
    assert m.coverage == 0.0 and math.isnan(m.epe) and math.isnan(m.bad1)


def test_disparity_errors() -> None:
    with pytest.raises(InputError, match="gt: no pixel holds a finite disparity > 0"):
        disparity_metrics(f32([1, 2]), f32([0, 0]))
    with pytest.raises(InputError, match="must match"):
        disparity_metrics(f32([1, 2]), f32([1, 2, 3]))
    with pytest.raises(InputError, match="pred: expected a float array"):
        disparity_metrics(np.array([1, 2]), f32([1, 2]))
