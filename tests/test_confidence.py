"""Per-pixel confidence: its sources, the combined score, the pipeline's map, --min-confidence."""

from __future__ import annotations

import attrs
import numpy as np
import pytest

from vpp4dc.completion.confidence import (
    COEFFICIENTS,
    FEATURES,
    LR_MISSING_PX,
    check_min_confidence,
    confidence_map,
    hint_count,
    hint_distance,
    hint_distance_confidence,
    lr_consistency,
    merged_error,
    threshold_depth,
)
from vpp4dc.completion.pipeline import Pipeline
from vpp4dc.errors import InputError, PluginError
from vpp4dc.evaluation.sparsification import sparsification_metrics
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.matching.matcher import MatcherInfo
from vpp4dc.matching.opencv_matchers import SGMMatcher
from vpp4dc.testing import check_matcher


def test_hint_distance_and_count():
    mask = np.zeros((20, 30), bool)
    mask[5, 7] = True
    d = hint_distance(mask)
    assert d.dtype == np.float32 and d[5, 7] == 0
    assert d[8, 11] == pytest.approx(5.0, abs=0.01)  # 3-4-5
    assert (hint_distance(np.zeros((4, 5), bool)) == 9).all()  # no hint: H + W everywhere
    mask[6, 7] = True
    c = hint_count(mask, window=3)
    assert c[5, 7] == 2 and c[7, 7] == 1 and c[9, 7] == 0
    with pytest.raises(InputError, match="hint_mask"):
        hint_distance(np.zeros((4, 5)))


def test_lr_consistency_is_zero_for_a_consistent_pair_and_the_difference_otherwise():
    h, w = 6, 20
    dl = np.full((h, w), 3.0, np.float32)
    dr = np.full((h, w), 3.0, np.float32)
    lr = lr_consistency(dl, dr)
    assert np.allclose(lr[:, 3:], 0)
    assert (lr[:, :3] == LR_MISSING_PX).all()  # x - d outside the right view
    dr[:, :10] = 5.0
    lr = lr_consistency(dl, dr)
    assert lr[0, 8] == pytest.approx(2.0) and lr[0, 15] == pytest.approx(0.0)
    dl[0, 15] = np.nan
    assert np.isnan(lr_consistency(dl, dr)[0, 15])


def test_merged_error_is_the_rms_of_the_finite_estimates():
    a = np.array([[3.0, np.nan, np.nan]], np.float32)
    b = np.array([[4.0, 2.0, np.nan]], np.float32)
    np.testing.assert_allclose(merged_error([a, b], (1, 3)), [[np.sqrt(12.5), 2.0, LR_MISSING_PX]])
    assert merged_error([], (1, 3)) is None


def test_confidence_falls_with_distance_to_hints_and_with_the_disparity_error():
    mask = np.zeros((40, 60), bool)
    mask[20, 30] = True
    disp = np.full((40, 60), 10.0, np.float32)
    conf = confidence_map(mask, disparity=disp)
    assert conf.dtype == np.float32 and conf.shape == (40, 60) and (conf >= 0).all() and (conf <= 1).all()
    assert conf[20, 31] > conf[20, 40] > conf[0, 0]
    err = np.zeros((40, 60), np.float32)
    err[:, 40:] = 6.0
    checked = confidence_map(mask, disparity=disp, errors=[err])
    assert checked[20, 45] < checked[20, 15]  # the same distance to the hint, a larger error
    unmatched = confidence_map(mask, disparity=disp, matched=np.zeros((40, 60), bool))
    assert (unmatched < conf).all()  # a filled hole is trusted less than a matched pixel
    depth = np.full((40, 60), 2.0, np.float32)
    depth[0, 0] = np.nan
    assert confidence_map(mask, disparity=disp, depth=depth)[0, 0] == 0
    assert len(COEFFICIENTS["checked"]) == len(FEATURES)


def _scene(seed: int = 5, h: int = 96, w: int = 128):
    from vpp4dc.training.synthetic import generate_scene

    frame = generate_scene(np.random.default_rng(seed), h, w)
    g = np.random.default_rng(seed)
    valid = np.flatnonzero(frame.depth > 0)
    pick = g.choice(valid, size=valid.size // 20, replace=False)
    sparse = np.zeros_like(frame.depth)
    sparse.flat[pick] = frame.depth.flat[pick]
    baseline = 12 * float(np.median(frame.depth[frame.depth > 0])) / frame.intrinsics.fx
    return frame, sparse, baseline


def test_every_completion_has_a_confidence_map_that_orders_errors_better_than_hint_distance():
    frame, sparse, baseline = _scene()
    pipe = Pipeline(rig=VirtualRig(frame.intrinsics, baseline=baseline), matcher=SGMMatcher(num_disparities=128))
    out = pipe.complete(frame.image, sparse)
    conf = out.confidence
    assert conf is not None and conf.shape == sparse.shape and conf.dtype == np.float32
    assert (conf >= 0).all() and (conf <= 1).all()
    holes = (frame.depth > 0) & (sparse == 0)
    ours = sparsification_metrics(out.depth, frame.depth, conf, mask=holes)
    base = sparsification_metrics(out.depth, frame.depth, hint_distance_confidence(sparse > 0), mask=holes)
    assert ours["ause_mae"] < base["ause_mae"] and ours["ause_rmse"] < base["ause_rmse"]
    checked = attrs.evolve(pipe, lr_check=True).complete(frame.image, sparse)
    np.testing.assert_array_equal(checked.depth, out.depth)  # the check changes the confidence only
    assert not np.array_equal(checked.confidence, conf)
    lr = sparsification_metrics(out.depth, frame.depth, checked.confidence, mask=holes)
    assert lr["ause_mae"] < base["ause_mae"]


def test_a_frame_without_hints_has_zero_confidence():
    pipe = Pipeline(rig=VirtualRig(Intrinsics(50, 50, 16, 12), baseline=0.1), matcher="sgm")
    with pytest.warns(RuntimeWarning, match="no valid hint"):
        out = pipe.complete(np.zeros((24, 32, 3), np.uint8), np.zeros((24, 32), np.float32))
    assert out.confidence is not None and (out.confidence == 0).all()


@attrs.define
class UncertainSGM:
    """SGM that also reports an uncertainty: large on the right half of the frame."""

    inner: SGMMatcher = attrs.Factory(lambda: SGMMatcher(num_disparities=64))
    bad: str = ""

    @property
    def info(self) -> MatcherInfo:
        return attrs.evolve(self.inner.info, name="uncertain-sgm", gives_uncertainty=True)

    def compute(self, left, right, *, context=None, hints=None, disparity_range=None):
        return self.inner.compute(left, right, context=context, disparity_range=disparity_range)

    def compute_with_uncertainty(self, left, right, **kwargs):
        disp = self.compute(left, right, **kwargs)
        unc = np.zeros(disp.shape, np.float32)
        unc[:, disp.shape[1] // 2:] = 8.0
        if self.bad == "nan":
            unc[0, 0] = np.nan
        if self.bad == "negative":
            unc[0, 0] = -1.0
        if self.bad == "shape":
            unc = unc[:, 1:]
        return disp, unc


def test_a_matchers_own_uncertainty_lowers_the_confidence_where_it_is_large():
    frame, sparse, baseline = _scene(seed=8, h=64, w=96)
    rig = VirtualRig(frame.intrinsics, baseline=baseline)
    plain = Pipeline(rig=rig, matcher=SGMMatcher(num_disparities=64)).complete(frame.image, sparse)
    out = Pipeline(rig=rig, matcher=UncertainSGM()).complete(frame.image, sparse)
    np.testing.assert_array_equal(out.depth, plain.depth)
    right, left = (slice(None), slice(64, None)), (slice(None), slice(0, 40))  # the padded pair's right half: x >= 48
    assert out.confidence[right].mean() < plain.confidence[right].mean() - 0.1
    assert out.confidence[left].mean() > out.confidence[right].mean() + 0.1


@pytest.mark.parametrize("bad", ["nan", "negative", "shape"])
def test_a_bad_uncertainty_is_a_plugin_error_and_fails_the_conformance_check(bad):
    frame, sparse, baseline = _scene(seed=8, h=64, w=96)
    pipe = Pipeline(rig=VirtualRig(frame.intrinsics, baseline=baseline), matcher=UncertainSGM(bad=bad))
    with pytest.raises(PluginError, match="uncertain-sgm.*uncertainty"):
        pipe.complete(frame.image, sparse)
    results = {r.check: r for r in check_matcher(UncertainSGM(bad=bad), on_fail="return")}
    assert results["info_honest"].status == "fail" and "uncertainty" in results["info_honest"].message


def test_the_conformance_kit_passes_a_well_behaved_uncertainty():
    results = {r.check: r.status for r in check_matcher(UncertainSGM(), on_fail="return")}
    assert results["info_honest"] == "pass"


def test_threshold_depth_leaves_unconfident_pixels_empty():
    depth = np.array([[1.0, 2.0, np.nan]], np.float32)
    conf = np.array([[0.9, 0.4, 0.0]], np.float32)
    np.testing.assert_array_equal(threshold_depth(depth, conf, 0.5), [[1.0, 0.0, 0.0]])
    for bad in (-0.1, 1.5, float("nan"), True, "0.5"):
        with pytest.raises(InputError, match="min_confidence"):
            check_min_confidence(bad)
    with pytest.raises(InputError, match="shape"):
        threshold_depth(depth, conf[:, :2], 0.5)


def test_complete_min_confidence_leaves_pixels_empty(tmp_path, capsys):
    from frames import plane_hints

    from vpp4dc.cli import main
    from vpp4dc.io import read_depth, write_depth, write_image

    image, sparse = plane_hints(48, 80, count=150)
    write_image(tmp_path / "rgb.png", image)
    write_depth(tmp_path / "sparse.png", sparse, format="kitti")
    common = ["complete", "--image", str(tmp_path / "rgb.png"), "--sparse", str(tmp_path / "sparse.png"),
              "--focal", "100", "--baseline", "0.2", "--matcher", "sgm"]
    assert main(common + ["-o", str(tmp_path / "all")]) == 0
    assert main(common + ["-o", str(tmp_path / "some"), "--min-confidence", "0.6"]) == 0
    full = read_depth(tmp_path / "all" / "rgb_depth.npy", format="npy")
    some = read_depth(tmp_path / "some" / "rgb_depth.npy", format="npy")
    assert (full > 0).all() and 0 < (some > 0).sum() < full.size
    np.testing.assert_array_equal(some[some > 0], full[some > 0])
    capsys.readouterr()
    assert main(common + ["-o", str(tmp_path / "bad"), "--min-confidence", "1.5"]) != 0
    assert "--min-confidence" in capsys.readouterr().err
    assert not (tmp_path / "bad" / "rgb_depth.npy").exists()


def test_an_ensembles_spread_enters_the_confidence():
    frame, sparse, baseline = _scene(seed=11, h=64, w=96)
    rig = VirtualRig(frame.intrinsics, baseline=baseline)
    single = Pipeline(rig=rig, matcher=SGMMatcher(num_disparities=64)).complete(frame.image, sparse)
    ens = Pipeline(rig=rig, matcher=SGMMatcher(num_disparities=64), ensemble=4).complete(frame.image, sparse)
    assert ens.ensemble is not None and ens.confidence is not None
    assert (ens.confidence >= 0).all() and (ens.confidence <= 1).all()
    spread = np.nan_to_num(ens.ensemble.spread)
    agree, disagree = spread == 0, spread > np.percentile(spread, 95)
    # where the members disagree most the confidence is lower than where they agree
    assert ens.confidence[disagree].mean() < ens.confidence[agree & (ens.ensemble.count > 1)].mean()
    assert not np.allclose(ens.confidence, single.confidence)


@pytest.mark.parametrize("direction", ["left", "below"])
def test_lr_check_works_in_every_rig_direction_and_refuses_a_non_bool(direction):
    frame, sparse, baseline = _scene(seed=3, h=64, w=96)
    rig = VirtualRig(frame.intrinsics, baseline=baseline, direction=direction)
    out = Pipeline(rig=rig, matcher=SGMMatcher(num_disparities=64), lr_check=np.True_).complete(frame.image, sparse)
    assert out.confidence.shape == sparse.shape and (out.confidence >= 0).all() and (out.confidence <= 1).all()
    with pytest.raises(InputError, match="lr_check"):
        Pipeline(rig=rig, matcher="sgm", lr_check="yes")
