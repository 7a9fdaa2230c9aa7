"""Sparsification curves, AUSE / AURG, and their place in ``vpp4dc eval`` records."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vpp4dc.errors import InputError
from vpp4dc.evaluation.runner import MethodSpec, evaluate
from vpp4dc.evaluation.sparsification import (
    RECORD_KEYS,
    sparsification,
    sparsification_metrics,
)


def test_a_hand_computed_curve_and_its_areas():
    err = np.array([1.0, 2.0, 3.0, 4.0])
    s = sparsification(err, confidence=np.array([4.0, 3.0, 2.0, 1.0]), steps=4)
    # removing 0, 1, 2, 3 of the least confident pixels leaves MAE 2.5, 2, 1.5, 1 (divided by 2.5)
    np.testing.assert_allclose(s.fractions, [0, 0.25, 0.5, 0.75])
    np.testing.assert_allclose(s.curves["mae"], [1.0, 0.8, 0.6, 0.4])
    np.testing.assert_allclose(s.curves["mae"], s.oracles["mae"])
    assert s.ause["mae"] == pytest.approx(0.0) and s.aurg["mae"] == pytest.approx(0.3)
    rmse = np.sqrt([30 / 4, 14 / 3, 5 / 2, 1]) / np.sqrt(30 / 4)
    np.testing.assert_allclose(s.curves["rmse"], rmse)


def test_reversed_confidence_is_worse_than_random_and_random_gains_nothing():
    g = np.random.default_rng(0)
    err = g.exponential(1.0, 5000)
    best = sparsification(err, -err)
    worst = sparsification(err, err)
    flat = sparsification(err, np.zeros_like(err))
    for key in ("mae", "rmse"):
        assert best.ause[key] == pytest.approx(0.0, abs=1e-12) and best.aurg[key] > 0.3
        assert worst.ause[key] > flat.ause[key] > best.ause[key]
        assert worst.aurg[key] < 0
        assert abs(flat.aurg[key]) < 0.05  # ties broken at random: a constant confidence is random


def test_sparsification_metrics_select_valid_ground_truth_and_the_mask():
    gt = np.full((4, 5), 2.0)
    gt[0, 0] = 0  # no ground truth there
    depth = gt + np.arange(20).reshape(4, 5) * 0.01
    conf = -np.arange(20, dtype=float).reshape(4, 5)  # least confident = largest error: the oracle
    m = sparsification_metrics(depth, gt, conf)
    assert set(m) == {"ause_mae", "ause_rmse", "aurg_mae", "aurg_rmse"}
    assert m["ause_mae"] == pytest.approx(0.0, abs=1e-12)
    flipped = sparsification_metrics(depth, gt, -conf, mask=np.arange(20).reshape(4, 5) % 2 == 0)
    assert flipped["ause_mae"] > 0.3 and flipped["aurg_mae"] < 0


@pytest.mark.parametrize("bad", ["shape", "nan", "steps", "empty"])
def test_bad_inputs_are_input_errors(bad):
    err, conf = np.ones(10), np.ones(10)
    with pytest.raises(InputError, match="sparsification"):
        if bad == "shape":
            sparsification(err, np.ones(9))
        elif bad == "nan":
            sparsification(np.array([1.0, np.nan]), np.ones(2))
        elif bad == "steps":
            sparsification(err, conf, steps=1)
        else:
            sparsification_metrics(np.ones((2, 2)), np.zeros((2, 2)), np.ones((2, 2)))


def test_eval_records_hold_ause_and_aurg_beside_the_other_metrics(tmp_path):
    from test_evaluation import make_samples

    methods = [MethodSpec.parse("nearest"), MethodSpec("sgm64", "vpp", "sgm", {"num_disparities": 64})]
    summary = evaluate(make_samples(2), methods, tmp_path, progress=False, images=False)
    assert not summary.failures
    rec = json.loads((tmp_path / "frames" / "frame0" / "sgm64.json").read_text())
    spars = rec["metrics"]["sparsification"]
    assert set(spars) == set(RECORD_KEYS) | {"curve_mae", "oracle_mae", "hint_curve_mae"}
    assert all(np.isfinite(spars[k]) for k in RECORD_KEYS)
    agg = json.loads((tmp_path / "metrics.json").read_text())
    for label in ("nearest", "sgm64"):
        assert set(agg[label]["sparsification"]) == set(RECORD_KEYS)
    header = (tmp_path / "metrics.csv").read_text().splitlines()[0].split(",")
    assert "ause_mae" in header and "hint_aurg_rmse" in header
    assert "ause_rmse" in (tmp_path / "metrics_frames.csv").read_text().splitlines()[0]
    assert len(rec["metrics"]["sparsification"]["curve_mae"]) == 50


def test_eval_draws_the_sparsification_curves_and_the_report_shows_them(tmp_path):
    from test_evaluation import make_samples

    from vpp4dc.evaluation.report import write_report
    from vpp4dc.io import read_image

    methods = [MethodSpec.parse("nearest"), MethodSpec("sgm64", "vpp", "sgm", {"num_disparities": 64})]
    evaluate(make_samples(2), methods, tmp_path, progress=False, images=False)
    plot = read_image(tmp_path / "sparsification.png")
    assert plot.shape[:2] == (460, 720) and (plot < 250).any()
    assert 'src="sparsification.png"' in write_report(tmp_path).read_text()
