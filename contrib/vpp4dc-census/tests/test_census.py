"""Tests of the ``census`` matcher, written the way a third-party plugin author would.

* the project's conformance kit (``vpp4dc.testing``), one pytest item per check;
* a constant 7 px shift of a random texture is recovered;
* the plugin is discovered through its entry point;
* a real KITTI DC frame is completed through the pipeline (skipped without the data).
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from vpp4dc_census import CensusMatcher, census_transform

import vpp4dc.matching.registry
from vpp4dc.matching.matcher import StereoMatcher
from vpp4dc.testing import check_matcher, parametrize_with_checks

REPO_ROOT = Path(__file__).resolve().parents[3]
KITTI_FRAME = REPO_ROOT.parent / "shared" / "data" / "kitti_dc" / "metric3d_kitti_demo_0000000005"


def shifted_pair(d: int, h: int = 96, w: int = 128, channels: int = 3, seed: int = 0):
    """Random texture pair with constant disparity ``d``: ``right[:, x - d] == left[:, x]``."""
    rng = np.random.default_rng(seed)
    tex = rng.uniform(0.0, 255.0, size=(h, w + d, channels)).astype(np.float32)
    return np.ascontiguousarray(tex[:, :w]), np.ascontiguousarray(tex[:, d : d + w])


# --------------------------------------------------------------------------- conformance kit


@parametrize_with_checks(["census"], options={"census": {"max_disparity": 32}})
def test_conformance(matcher, check):
    check(matcher)


def test_check_matcher_all_pass_with_other_options():
    results = check_matcher(
        "census", options={"max_disparity": 24, "window": 7, "aggregate": 3, "subpixel": False, "lr_check": None}
    )
    assert all(r.status == "pass" for r in results if r.check not in ("recreatable_from_name", "batch"))
    assert {r.check: r.status for r in results}["batch"] == "skip"  # census has no compute_batch


# --------------------------------------------------------------------------- direct tests


@pytest.mark.parametrize("channels", [1, 3])
def test_constant_7px_shift_recovered(channels):
    left, right = shifted_pair(7, channels=channels)
    m = CensusMatcher(max_disparity=32)
    disp = m.compute(left, right)
    assert disp.shape == (96, 128) and disp.dtype == np.float32
    interior = disp[4:-4, 40:-4]
    valid = np.isfinite(interior)
    assert valid.mean() > 0.9
    assert np.median(np.abs(interior[valid] - 7.0)) < 0.25
    assert np.mean(np.abs(interior[valid] - 7.0) < 1.0) > 0.95


def test_nan_where_x_minus_d_negative_and_within_range():
    left, right = shifted_pair(7)
    disp = CensusMatcher(max_disparity=32, lr_check=None).compute(left, right)
    cols = np.arange(disp.shape[1])[None, :].repeat(disp.shape[0], 0)
    finite = np.isfinite(disp)
    assert np.all(cols[finite] - np.round(disp[finite]) >= 0)
    assert np.nanmax(disp) <= 32 and np.nanmin(disp) >= 0


def test_lr_check_removes_occlusions():
    left, right = shifted_pair(7)
    with_lr = CensusMatcher(max_disparity=32).compute(left, right)
    without = CensusMatcher(max_disparity=32, lr_check=None).compute(left, right)
    assert np.isnan(with_lr).sum() > np.isnan(without).sum()
    # the leftmost 7 columns have no match in the right view: mostly rejected
    assert np.isnan(with_lr[:, :7]).mean() > 0.5


def test_inputs_not_modified_and_picklable():
    left, right = shifted_pair(5, h=32, w=48)
    l0, r0 = left.copy(), right.copy()
    m = CensusMatcher(max_disparity=16)
    a = m.compute(left, right)
    assert np.array_equal(left, l0) and np.array_equal(right, r0)
    b = pickle.loads(pickle.dumps(m)).compute(left, right)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    assert isinstance(m, StereoMatcher)


def test_census_transform_bits():
    grey = np.arange(25, dtype=np.float32).reshape(5, 5)
    code = census_transform(grey, 3)
    assert code.dtype == np.uint64
    # centre pixel: the 4 neighbours before it (row above, left) are darker -> bits 0..3
    assert int(code[2, 2]) == 0b00001111
    assert census_transform(grey, 7).dtype == np.uint64


@pytest.mark.parametrize(
    "kwargs",
    [{"max_disparity": 0}, {"window": 4}, {"window": 9}, {"aggregate": 2}, {"lr_check": -1.0}, {"max_disparity": 1.5}],
)
def test_bad_options_rejected(kwargs):
    with pytest.raises(ValueError):
        CensusMatcher(**kwargs)


# --------------------------------------------------------------------------- plugin discovery


def test_discovered_through_entry_point():
    vpp4dc.matching.registry.reset()
    try:
        regs = {r.name: r for r in vpp4dc.matching.registry.list_matchers()}
        assert "census" in regs
        assert regs["census"].distribution == "vpp4dc-census"
        m = vpp4dc.matching.registry.create_matcher("census", max_disparity=40)
        assert isinstance(m, CensusMatcher) and m.info.max_disparity == 40
    finally:
        vpp4dc.matching.registry.reset()


# --------------------------------------------------------------------------- a real frame


@pytest.mark.skipif(not KITTI_FRAME.is_dir(), reason=f"KITTI DC frame not found: {KITTI_FRAME}")
def test_completes_real_kitti_frame():
    from vpp4dc.datasets import open_dataset
    from vpp4dc.completion.pipeline import Pipeline
    from vpp4dc.geometry.rig import VirtualRig

    sample = open_dataset(KITTI_FRAME)[0]
    pipe = Pipeline(rig=VirtualRig(sample.intrinsics, 0.54), matcher=CensusMatcher(max_disparity=192))
    out = pipe.complete(sample.image, sample.sparse_depth)
    assert out.depth.shape == sample.gt_depth.shape
    gt = np.asarray(sample.gt_depth, dtype=np.float64)
    valid = np.isfinite(gt) & (gt > 0) & np.isfinite(out.depth)
    assert valid.mean() > 0.0
    rel = np.abs(out.depth[valid] - gt[valid]) / gt[valid]
    assert float(np.median(rel)) < 0.2, f"median relative error {np.median(rel):.3f}"
