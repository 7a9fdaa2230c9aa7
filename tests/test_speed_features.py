"""Issue 21: the O(pixels) nearest fill, hints made from the hint pixels only, and the
per-frame disparity search range of the OpenCV matchers (``MatcherInfo.adapts_range``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vpp4dc.completion import baselines
from vpp4dc.completion.baselines import nearest_interpolation, nearest_valid_pixel
from vpp4dc.completion.pipeline import Pipeline
from vpp4dc.errors import InputError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.geometry.hints import Hints
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.matching.matcher import MatcherInfo
from vpp4dc.matching.opencv_matchers import RANGE_FACTOR, RANGE_MARGIN_PX, BMMatcher, SGMMatcher

needs_native = pytest.mark.skipif(baselines._nearest is None, reason="vpp4dc.completion._nearest is not built")


def brute_nearest(valid: np.ndarray) -> np.ndarray:
    """Flat index of the nearest valid pixel by exhaustive search (argmin = row-major first on ties)."""
    h, w = valid.shape
    ys, xs = np.nonzero(valid)
    yy, xx = np.mgrid[0:h, 0:w]
    d = (yy[..., None] - ys) ** 2 + (xx[..., None] - xs) ** 2
    return (ys * w + xs)[np.argmin(d, axis=-1)]


# --------------------------------------------------------------------------- nearest fill


@pytest.mark.parametrize("native", [pytest.param(True, marks=needs_native), False])
def test_nearest_valid_pixel_is_exact_with_row_major_ties(native: bool) -> None:
    rng = np.random.default_rng(0)
    for _ in range(400):
        h, w = (int(v) for v in rng.integers(1, 13, 2))
        valid = rng.random((h, w)) < rng.choice([0.02, 0.1, 0.3, 0.7])
        valid.flat[rng.integers(valid.size)] = True
        np.testing.assert_array_equal(nearest_valid_pixel(valid, native=native), brute_nearest(valid))


@needs_native
def test_nearest_valid_pixel_regular_grids_are_all_ties() -> None:
    # points on a lattice: every pixel half-way between them is a 2- or 4-way tie
    for step in (2, 3, 4):
        valid = np.zeros((17, 23), bool)
        valid[::step, ::step] = True
        valid[1::step * 2, 1::step * 2] = True
        np.testing.assert_array_equal(nearest_valid_pixel(valid, native=True), brute_nearest(valid))


@needs_native
def test_native_and_numpy_nearest_fill_agree_on_a_frame_with_large_holes() -> None:
    rng = np.random.default_rng(3)
    sparse = np.zeros((90, 300), np.float32)
    sparse[40:, :] = rng.uniform(1, 80, (50, 300)).astype(np.float32)
    sparse[rng.random(sparse.shape) < 0.4] = 0  # matcher-like holes, an empty top band
    a = sparse.ravel()[nearest_valid_pixel(sparse > 0, native=True)]
    b = sparse.ravel()[nearest_valid_pixel(sparse > 0, native=False)]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(nearest_interpolation(sparse), a.reshape(sparse.shape))


def test_native_nearest_refused_when_not_built(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(baselines, "_nearest", None)
    with pytest.raises(InputError, match="not built"):
        nearest_valid_pixel(np.ones((2, 2), bool), native=True)
    assert nearest_valid_pixel(np.eye(3, dtype=bool)).tolist() == [[0, 0, 4], [0, 4, 4], [4, 4, 8]]  # ties: row-major first


# --------------------------------------------------------------------------- hints


def test_hints_from_depth_map_converts_only_the_hint_pixels() -> None:
    depth = np.zeros((40, 60), np.float32)
    depth[5, 7], depth[20, 3], depth[39, 59], depth[10, 10] = 2.0, 4.0, 8.0, np.inf
    seen: list[tuple[int, ...]] = []

    def convert(z: np.ndarray) -> np.ndarray:
        seen.append(z.shape)
        with np.errstate(divide="ignore"):
            return np.where(np.isfinite(z), 100.0 / z, 0.0)

    hints = Hints.from_depth_map(depth, convert)
    assert seen == [(4,)]  # the 4 pixels > 0, never the 2400-pixel map
    assert hints.y.tolist() == [5, 20, 39] and hints.x.tolist() == [7, 3, 59]  # inf depth: no hint
    assert hints.disparity.tolist() == [50.0, 25.0, 12.5] and hints.shape == (40, 60)
    with pytest.raises(InputError, match="returned shape"):
        Hints.from_depth_map(depth, lambda z: z[:1])


def test_pipeline_hints_equal_the_whole_map_conversion() -> None:
    rng = np.random.default_rng(1)
    rig = VirtualRig(Intrinsics(fx=700.0, fy=700.0, cx=50.0, cy=30.0), baseline=0.3, direction="above")
    depth = np.where(rng.random((60, 100)) < 0.05, rng.uniform(1, 50, (60, 100)), 0).astype(np.float32)
    hints = Pipeline(rig=rig, matcher=SGMMatcher()).hints_from_depth(depth)
    assert len(Hints.from_depth_map(np.zeros((100, 60)), lambda z: z)) == 0  # no hint at all
    expected = Hints.from_disparity_map(np.ascontiguousarray(rig.to_canonical(rig.depth_to_disparity(depth, dtype=np.float64))))
    assert hints.shape == expected.shape == (100, 60)
    np.testing.assert_array_equal(hints.y, expected.y)
    np.testing.assert_array_equal(hints.x, expected.x)
    np.testing.assert_array_equal(hints.disparity, expected.disparity)


# --------------------------------------------------------------------------- search range


def test_matcher_info_adapts_range_is_off_by_default() -> None:
    assert MatcherInfo(name="plugin").adapts_range is False
    assert SGMMatcher().info.adapts_range and BMMatcher().info.adapts_range
    assert not SGMMatcher(adapt_range=False).info.adapts_range
    with pytest.raises(ValueError, match="adapt_range"):
        SGMMatcher(adapt_range=1)  # type: ignore[arg-type]


@pytest.mark.parametrize("config", [{}, {"min_disparity": 16, "num_disparities": 64}, {"num_disparities": 16}])
def test_search_range_covers_the_hints_with_margin_inside_the_configured_range(config: dict) -> None:
    m = SGMMatcher(**config)
    lo0 = m.options["min_disparity"]
    top = lo0 + m.options["num_disparities"]
    rng = np.random.default_rng(2)
    for _ in range(500):
        lo, hi = np.sort(rng.uniform(0, 1.3 * top, 2))
        first, count = m.search_range((lo, hi))
        assert count % 16 == 0 and count >= 16
        assert lo0 <= first and first + count <= top  # never beyond what was configured
        # the widened hint range is searched wherever the configuration allows it
        assert first <= max(lo0, min(np.floor(lo / RANGE_FACTOR) - RANGE_MARGIN_PX, top - 16))
        assert first + count - 1 >= min(top - 1, hi * RANGE_FACTOR + RANGE_MARGIN_PX)
    assert m.search_range(None) == (lo0, top - lo0)
    with pytest.raises(InputError, match="disparity_range"):
        m.search_range((5.0, np.nan))
    with pytest.raises(InputError, match="disparity_range"):
        m.search_range((9.0, 3.0))


def test_narrow_search_is_fewer_disparities_and_keeps_the_matches() -> None:
    rng = np.random.default_rng(4)
    h, w, d = 64, 160, 12
    right = rng.uniform(0, 255, (h, w + d, 3)).astype(np.float32)
    left = np.ascontiguousarray(right[:, :w])
    right = np.ascontiguousarray(right[:, d:])
    m = SGMMatcher()
    assert m.search_range((d - 1.0, d + 1.0)) == (0, 32)
    full = m.compute(left, right)
    narrow = m.compute(left, right, disparity_range=(d - 1.0, d + 1.0))
    both = np.isfinite(full) & np.isfinite(narrow)
    assert both.mean() > 0.8
    assert np.abs(narrow[both] - d).max() < 0.5 and np.abs(full[both] - d).max() < 0.5
    bm = BMMatcher()
    assert np.nanmedian(bm.compute(left, right, disparity_range=(d, d))) == pytest.approx(d, abs=0.5)


class RecordingMatcher:
    """A matcher that records the keyword arguments the pipeline passes."""

    def __init__(self, adapts: bool) -> None:
        self.calls: list[dict[str, Any]] = []
        self._adapts = adapts

    @property
    def info(self) -> MatcherInfo:
        return MatcherInfo(name="recording", adapts_range=self._adapts)

    def compute(self, left: np.ndarray, right: np.ndarray, **kwargs: Any) -> np.ndarray:
        self.calls.append(kwargs)
        return np.full(left.shape[:2], 20.0, np.float32)


@pytest.mark.parametrize("adapts", [False, True])
def test_pipeline_passes_the_hint_range_only_to_adapting_matchers(adapts: bool) -> None:
    rig = VirtualRig(Intrinsics(fx=100.0, fy=100.0, cx=40.0, cy=20.0), baseline=0.5)
    depth = np.zeros((40, 80), np.float32)
    depth[10, 10], depth[30, 50], depth[20, 70] = 2.0, 5.0, 4.0  # disparities 25, 10, 12.5 px
    matcher = RecordingMatcher(adapts)
    Pipeline(rig=rig, matcher=matcher).complete(None, depth)
    (call,) = matcher.calls
    if adapts:
        assert call["disparity_range"] == (10.0, 25.0)
    else:
        assert "disparity_range" not in call


# --------------------------------------------------------------------------- benchmarks


def test_benchmarks_refuse_without_the_kitti_frame(tmp_path: Path) -> None:
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_projector.py"
    env = {**os.environ, "VPP4DC_DATA": str(tmp_path)}  # a data folder without the frame
    out = subprocess.run([sys.executable, str(script), "--runs", "1"], capture_output=True, text=True, env=env,
                         cwd=str(tmp_path), timeout=120)
    assert out.returncode != 0
    assert "KITTI-DC frame is not at" in out.stderr and "--synthetic" in out.stderr
    assert out.stdout == ""  # no figure printed from a fallback frame
