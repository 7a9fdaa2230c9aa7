"""KITTI leaderboard units and protocol: the devkit's background fill, mm and 1/km, ``eval --units kitti``."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from vpp4dc.cli import main
from vpp4dc.datasets.embedded import Sample
from vpp4dc.errors import InputError
from vpp4dc.evaluation.metrics import depth_metrics, devkit_fill, kitti_leaderboard_metrics
from vpp4dc.evaluation.runner import MethodSpec, evaluate
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.io import write_depth, write_image


def devkit_loops(pred: np.ndarray) -> np.ndarray:
    """``DepthImage::interpolateBackground`` of the KITTI depth devkit, transcribed loop for loop."""
    d = np.where(np.isfinite(pred) & (pred > 0), pred, -1.0).astype(np.float64)
    h, w = d.shape
    for v in range(h):
        count = 0
        for u in range(w):
            if d[v, u] >= 0:
                if count >= 1:
                    u1, u2 = u - count, u - 1
                    if u1 > 0 and u2 < w - 1:
                        d[v, u1:u2 + 1] = min(d[v, u1 - 1], d[v, u2 + 1])
                count = 0
            else:
                count += 1
        for u in range(w):
            if d[v, u] >= 0:
                d[v, :u] = d[v, u]
                break
        for u in range(w - 1, -1, -1):
            if d[v, u] >= 0:
                d[v, u + 1:] = d[v, u]
                break
    for u in range(w):
        for v in range(h):
            if d[v, u] >= 0:
                d[:v, u] = d[v, u]
                break
        for v in range(h - 1, -1, -1):
            if d[v, u] >= 0:
                d[v + 1:, u] = d[v, u]
                break
    return d


@pytest.mark.parametrize("seed", range(6))
def test_devkit_fill_equals_the_devkit_loops(seed: int):
    rng = np.random.default_rng(seed)
    h, w = rng.integers(1, 14, size=2)
    pred = rng.uniform(1, 80, size=(h, w))
    pred[rng.random((h, w)) < rng.uniform(0.2, 0.95)] = 0.0
    pred[rng.random((h, w)) < 0.05] = np.nan
    if h > 2:
        pred[rng.integers(0, h)] = 0.0  # a whole empty row (between filled ones it stays empty)
    np.testing.assert_array_equal(devkit_fill(pred), devkit_loops(pred))


def test_devkit_fill_takes_the_smaller_neighbour_then_extends_rows_and_columns():
    pred = np.array([[0.0, 2.0, 0.0, 0.0, 5.0, 0.0],
                     [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                     [7.0, 0.0, 3.0, 0.0, 0.0, 0.0],
                     [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(devkit_fill(pred), [
        [2, 2, 2, 2, 5, 5],       # interior run: min(2, 5); ends extended
        [-1, -1, -1, -1, -1, -1],  # an empty row between filled rows stays empty (-1), as in the devkit
        [7, 3, 3, 3, 3, 3],
        [7, 3, 3, 3, 3, 3],       # the last filled row extended downwards
    ])
    with pytest.raises(InputError, match="dtype"):
        devkit_fill(np.zeros((2, 2), np.uint16))


def test_leaderboard_numbers_are_the_hand_computed_ones():
    gt = np.array([[10.0, 20.0, 0.0],
                   [40.0, 0.0, 8.0]])
    pred = np.array([[12.0, 0.0, 30.0],   # (0, 1) is a hole: the fill gives min(12, 30) = 12
                     [40.0, 0.0, 10.0]])
    m = kitti_leaderboard_metrics(pred, gt)
    # scored: every GT pixel, the hole included: errors 2, 8, 0, 2 m
    assert m.n == 4 and m.filled == 1 and m.unfilled == 0 and m.coverage == pytest.approx(0.75)
    assert m.mae == pytest.approx(1000 * 12 / 4)                      # 3000 mm
    assert m.rmse == pytest.approx(1000 * np.sqrt((4 + 64 + 0 + 4) / 4))  # 4242.64 mm
    inv = [abs(1 / 10 - 1 / 12), abs(1 / 20 - 1 / 12), 0.0, abs(1 / 8 - 1 / 10)]
    assert m.imae == pytest.approx(1000 * np.mean(inv))               # 1/km
    assert m.irmse == pytest.approx(1000 * np.sqrt(np.mean(np.square(inv))))
    paper = depth_metrics(pred, gt)  # the paper's protocol drops the hole and reports coverage
    assert paper.mae == pytest.approx(4 / 3) and paper.coverage == pytest.approx(0.75)


def test_leaderboard_scores_the_submission_png_values_and_unreachable_rows():
    gt = np.full((3, 2), 10.0)
    pred = np.array([[10.001, 10.001], [0.0, 0.0], [10.0, 10.0]])
    q = kitti_leaderboard_metrics(pred, gt)  # 10.001 m is stored as round(2560.256) / 256 = 10 m
    assert q.unfilled == 2 and q.filled == 0
    assert q.mae == pytest.approx(1000 * (2 * 11.0) / 6)  # the middle row holds -1 m: |10 - (-1)|
    f = kitti_leaderboard_metrics(pred, gt, quantize=False)
    assert f.mae == pytest.approx(1000 * (2 * 0.001 + 2 * 11.0) / 6)
    with pytest.raises(InputError, match="shape"):
        kitti_leaderboard_metrics(pred, gt[:2])
    with pytest.raises(InputError, match="no pixel"):
        kitti_leaderboard_metrics(pred, np.zeros_like(gt))


def small_sample(name: str, seed: int) -> Sample:
    rng = np.random.default_rng(seed)
    h, w = 24, 32
    gt = rng.uniform(5, 30, size=(h, w)).astype(np.float32)
    sparse = np.zeros_like(gt)
    sparse[::4, ::4] = gt[::4, ::4]
    image = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    return Sample(name=name, image=image, sparse_depth=sparse, gt_depth=gt,
                  intrinsics=Intrinsics(fx=30.0, fy=30.0, cx=16.0, cy=12.0), baseline=0.5)


def test_evaluate_units_kitti_records_tables_and_the_mean_of_frames(tmp_path: Path):
    samples = [small_sample("a", 0), small_sample("b", 1)]
    method = MethodSpec.parse("nearest")
    summary = evaluate(samples, [method], tmp_path / "out", units="kitti", images=False, progress=False)
    rec = json.loads((tmp_path / "out" / "frames" / "a" / "nearest.json").read_text())
    from vpp4dc.completion.baselines import NearestBaseline

    expected = [kitti_leaderboard_metrics(NearestBaseline().complete(s.image, s.sparse_depth), s.gt_depth)
                for s in samples]
    assert rec["metrics"]["kitti"]["mae"] == pytest.approx(expected[0].mae)
    assert summary.aggregate["nearest"]["kitti"]["rmse"] == pytest.approx(np.mean([e.rmse for e in expected]))
    rows = list(csv.DictReader((tmp_path / "out" / "metrics.csv").open()))
    assert float(rows[0]["kitti_mae_mm"]) == pytest.approx(np.mean([e.mae for e in expected]), rel=1e-5)
    assert "kitti_irmse_1km" in rows[0]
    paper = evaluate(samples, [method], tmp_path / "out", images=False, progress=False)  # other mode: recomputed
    assert paper.recomputed == 2 and "kitti" not in paper.aggregate["nearest"]
    with pytest.raises(InputError, match="units"):
        evaluate(samples, [method], tmp_path / "x", units="mm", progress=False)


def test_cli_eval_units_kitti_prints_mm_and_per_km(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    data = tmp_path / "data"
    for i in range(2):
        s = small_sample(f"f{i}", i)
        write_image(data / "image" / f"{s.name}.png", s.image)
        write_depth(data / "sparse" / f"{s.name}.png", s.sparse_depth)
        write_depth(data / "gt" / f"{s.name}.png", s.gt_depth)
    (data / "intrinsics.txt").write_text("30 0 16\n0 30 12\n0 0 1\n")
    code = main(["eval", str(data), "--kind", "folder", "--method", "linear", "--units", "kitti",
                 "-o", str(tmp_path / "out"), "--no-images", "--no-report"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    board = out["kitti_leaderboard"]["linear"]
    assert set(board) == {"mae_mm", "rmse_mm", "imae_1_km", "irmse_1_km", "coverage"}
    recs = [json.loads((tmp_path / "out" / "frames" / f / "linear.json").read_text()) for f in ("f0", "f1")]
    assert board["mae_mm"] == pytest.approx(np.mean([r["metrics"]["kitti"]["mae"] for r in recs]))
    all_mae_m = np.mean([r["metrics"]["all"]["mae"] for r in recs])
    assert 0 < all_mae_m and board["mae_mm"] >= 1000 * all_mae_m * 0.99  # millimetres beside the paper's metres
    assert "devkit" in out["kitti_protocol"] and "mm" in out["kitti_protocol"]
    with pytest.raises(SystemExit):  # argparse refuses other units
        main(["eval", str(data), "--units", "km", "-o", str(tmp_path / "o2")])
