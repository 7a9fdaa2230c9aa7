"""Issue 16, items 1 and 3: ``eval`` never reuses a record made with other settings, and hint,
limit and fusion options are applied or refused, never silently ignored (no NaN metrics with exit 0)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from frames import plane_frame_files
from test_evaluation import make_samples, write_user_folder

from vpp4dc.cli import main
from vpp4dc.datasets.folder import FolderDataset
from vpp4dc.datasets.hint_sampling import sample_random_hints
from vpp4dc.errors import InputError
from vpp4dc.evaluation import runner
from vpp4dc.evaluation.runner import MethodSpec, evaluate, reusable_record, stale_reason
from vpp4dc.io import write_depth, write_image

SGM = '{"label": "sgm", "matcher": "sgm", "options": {"num_disparities": 16}}'
NEAREST = MethodSpec.parse("nearest")


def eval_cli(capsys, root: Path, out: Path, *flags: str) -> tuple[int, dict, str]:
    rc = main(["eval", str(root), "--kind", "folder", "--method", "nearest", "--method", SGM, "-o", str(out), *flags])
    captured = capsys.readouterr()
    return rc, (json.loads(captured.out) if captured.out.strip() else {}), captured.err


# -- item 1: a record is reused only when everything that determined it is equal


def test_a_rerun_with_other_hints_recomputes_instead_of_relabelling_old_records(tmp_path, capsys):
    root = write_user_folder(tmp_path / "data", 4)
    out, fresh = tmp_path / "out", tmp_path / "fresh"
    rc, first, _ = eval_cli(capsys, root, out, "--hints", "100")
    assert rc == 0 and first["computed"] == 8
    rc, second, err = eval_cli(capsys, root, out, "--hints", "1500")  # the issue: "skipped: 4", old metrics
    assert rc == 0 and second["skipped"] == 0 and second["computed"] == 8 and second["recomputed"] == 8
    assert second["changes"] == ["dataset option count: 100 -> 1500"]
    assert "8 record(s) recomputed (settings changed: dataset option count: 100 -> 1500)" in err
    rc, alone, _ = eval_cli(capsys, root, fresh, "--hints", "1500")
    assert alone["non_hint_mae_m"] == second["non_hint_mae_m"] != first["non_hint_mae_m"]
    records = [json.loads(p.read_text()) for p in sorted((out / "frames").glob("*/*.json"))]
    assert len(records) == 8 and {r["hints"] for r in records} == {1500}
    run = json.loads((out / "run.json").read_text())
    assert run["hints"] == second["hints_used"] == "1500 per frame, random from the ground truth, seed 0"
    assert "hints 1500 per frame" in (out / "report.html").read_text()
    rc, third, _ = eval_cli(capsys, root, out, "--hints", "1500")
    assert third["skipped"] == 8 and third["computed"] == 0 and third["recomputed"] == 0


def test_records_are_recomputed_when_the_seed_or_the_dataset_folder_changes(tmp_path):
    root = write_user_folder(tmp_path / "data", 2)
    out = tmp_path / "out"
    assert evaluate(FolderDataset(root, count=200).loaders(), [NEAREST], out, progress=False).computed == 2
    again = evaluate(FolderDataset(root, count=200).loaders(), [NEAREST], out, progress=False)
    assert again.skipped == 2 and again.recomputed == 0
    seed = evaluate(FolderDataset(root, count=200, seed=4).loaders(), [NEAREST], out, progress=False)
    assert seed.recomputed == 2 and seed.changes == ("dataset option seed: 0 -> 4",)
    other = shutil.copytree(root, tmp_path / "other")  # same frame names, another dataset
    moved = evaluate(FolderDataset(other, count=200, seed=4).loaders(), [NEAREST], out, progress=False)
    assert moved.recomputed == 2 and moved.changes[0].startswith("dataset root:")
    rec = json.loads((out / "frames" / "frame0" / "nearest.json").read_text())
    assert rec["determinants"]["data"]["dataset"]["options"]["seed"] == 4
    assert rec["determinants"]["data"]["dataset"]["root"] == str(other.resolve())
    assert rec["determinants"]["metrics_version"] == runner.METRICS_VERSION


def test_records_of_in_memory_samples_are_recomputed_when_their_data_changes(tmp_path):
    samples = make_samples(2)
    evaluate(samples, [NEAREST], tmp_path, progress=False)
    changed = make_samples(2)
    changed[1].gt_depth[:] *= 2  # same name, other ground truth
    summary = evaluate(changed, [NEAREST], tmp_path, progress=False)
    assert summary.skipped == 1 and summary.recomputed == 1 and summary.changes == ("sample data sha256 changed",)
    path = tmp_path / "frames" / "frame1" / "nearest.json"
    assert reusable_record(path, NEAREST, changed[1]) is not None
    assert reusable_record(path, NEAREST, samples[1]) is None
    assert stale_reason(path, NEAREST, samples[1]).startswith("sample data sha256")


def test_records_of_another_metrics_version_or_without_determinants_are_recomputed(tmp_path, monkeypatch):
    samples = make_samples(2)
    evaluate(samples, [NEAREST], tmp_path, progress=False)
    monkeypatch.setattr(runner, "METRICS_VERSION", runner.METRICS_VERSION + 1)
    summary = evaluate(samples, [NEAREST], tmp_path, progress=False)
    assert summary.recomputed == 2 and summary.changes[0].startswith("metrics code version:")
    path = tmp_path / "frames" / "frame0" / "nearest.json"
    rec = json.loads(path.read_text())
    del rec["determinants"]  # what older versions wrote: nothing proves how it was made
    path.write_text(json.dumps(rec))
    assert stale_reason(path, NEAREST, samples[0]) == "made by an older vpp4dc that recorded no determinants"
    assert evaluate(samples, [NEAREST], tmp_path, progress=False).recomputed == 1


def test_a_stale_record_of_a_frame_that_now_fails_is_removed_not_reported(tmp_path, capsys):
    root = write_user_folder(tmp_path / "data", 1)
    out = tmp_path / "out"
    assert eval_cli(capsys, root, out, "--hints", "100")[0] == 0
    rc, result, err = eval_cli(capsys, root, out, "--hints", "3840")  # every GT pixel a hint: fails
    assert rc == 1 and "nothing is left to evaluate outside them" in result["failures"]["frame0"]
    assert not (out / "frames" / "frame0" / "nearest.json").exists()  # not left to pass for the new settings
    assert not (out / "frames" / "frame0" / "nearest_depth.png").exists()
    assert json.loads((out / "metrics.json").read_text())["nearest"]["time"]["frames"] == 0


# -- item 3: hint options, --limit, --fusion-radius: applied or refused


def test_hints_on_a_folder_with_real_sparse_input_keep_a_random_subset_of_it(tmp_path, capsys):
    arrays = plane_frame_files(tmp_path / "data")  # 150 real sparse points
    real = arrays["sparse"] > 0
    rc, result, _ = eval_cli(capsys, tmp_path / "data", tmp_path / "o50", "--hints", "50")
    assert rc == 0 and result["hints_used"] == "50 per frame, a random subset of the real sparse input, seed 0"
    s = FolderDataset(tmp_path / "data", count=50)[0]
    assert int((s.sparse_depth > 0).sum()) == 50 and np.all(real[s.sparse_depth > 0])
    assert s.sampling.source == "sparse" and s.sampling.density == pytest.approx(50 / 150)
    assert int((FolderDataset(tmp_path / "data", density=0.5)[0].sparse_depth > 0).sum()) == 75
    assert int((FolderDataset(tmp_path / "data")[0].sparse_depth > 0).sum()) == 150  # no option: all of them
    assert "hints 50 per frame, a random subset" in (tmp_path / "o50" / "report.html").read_text()
    rc, result, _ = eval_cli(capsys, tmp_path / "data", tmp_path / "o500", "--hints", "500")
    assert rc == 1
    assert "500 hints asked for, but there are only 150 valid pixels" in result["failures"]["frame0"]


def test_scan_line_hints_on_a_folder_with_real_sparse_input_are_refused(tmp_path):
    plane_frame_files(tmp_path / "data")
    with pytest.raises(InputError, match="scan lines from the ground truth.*real sparse input"):
        FolderDataset(tmp_path / "data", hints="scanlines")


def test_hints_that_a_reader_would_ignore_are_refused(tmp_path, capsys):
    frame = tmp_path / "kitti" / "f0"
    g = np.random.default_rng(0)
    write_image(frame / "image.png", g.integers(0, 256, (48, 80, 3), dtype=np.uint8))
    gt = np.broadcast_to(np.linspace(4, 6, 80, dtype=np.float32), (48, 80)).copy()
    write_depth(frame / "groundtruth_depth.png", gt, format="kitti")
    write_depth(frame / "velodyne_raw.png", sample_random_hints(gt, count=40)[0], format="kitti")
    (frame / "intrinsics.txt").write_text("100 0 40\n0 100 24\n0 0 1\n")
    args = ["eval", str(tmp_path / "kitti"), "--dataset-options", '{"crop": "none"}', "--method", "nearest",
            "--hints", "5", "-o", str(tmp_path / "out")]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "--hints 5" in err and "velodyne_raw.png" in err and "use_velodyne" in err
    assert not (tmp_path / "out" / "frames").exists()  # refused before any work
    assert main(args[:-4] + ["-o", str(tmp_path / "out")]) == 0  # without --hints: the real input


@pytest.mark.parametrize("limit", ["0", "-3"])
def test_a_limit_below_one_is_an_error_not_an_empty_run(tmp_path, capsys, limit):
    root = write_user_folder(tmp_path / "data", 1)
    for args in (["eval", str(root), "--method", "nearest", "--limit", limit, "-o", str(tmp_path / "e")],
                 ["sweep", "baseline", str(root), "--limit", limit, "-o", str(tmp_path / "s")],
                 ["complete", "--input-folder", str(root), "--matcher", "sgm", "--limit", limit,
                  "-o", str(tmp_path / "c")]):
        assert main(args) == 1, args
        assert f"limit: the number of frames to run must be an integer >= 1, got {limit}" in capsys.readouterr().err
    with pytest.raises(InputError, match="no frame to evaluate"):
        evaluate([], [NEAREST], tmp_path / "api", progress=False)


def test_more_hints_than_ground_truth_pixels_is_an_error_naming_both_numbers(tmp_path, capsys):
    root = write_user_folder(tmp_path / "data", 2)
    rc, result, _ = eval_cli(capsys, root, tmp_path / "out", "--hints", "5000")
    assert rc == 1 and set(result["failures"]) == {"frame0", "frame1"}
    assert "5000 hints asked for, but there are only 3840 valid pixels" in result["failures"]["frame0"]
    with pytest.raises(InputError, match="5000 hints asked for, but there are only 3840"):
        sample_random_hints(np.ones((48, 80), np.float32), count=5000)


def test_no_metric_is_ever_nan_with_exit_0(tmp_path, capsys):
    # every GT pixel a hint: nothing outside them to evaluate
    root = write_user_folder(tmp_path / "data", 1)
    rc, result, _ = eval_cli(capsys, root, tmp_path / "all", "--density", "1")
    assert rc == 1 and "all 3840 valid ground-truth pixels are hints" in result["failures"]["frame0"]
    # no ground truth at all (a folder with only sparse/)
    plane_frame_files(tmp_path / "nogt")
    shutil.rmtree(tmp_path / "nogt" / "gt")
    rc, result, _ = eval_cli(capsys, tmp_path / "nogt", tmp_path / "o")
    assert rc == 1 and "no valid ground-truth pixel to evaluate" in result["failures"]["frame0"]


class _Constant:
    """A method whose depth is one value everywhere (NaN: it gave nothing; 1e300 m: errors overflow)."""

    weights = None

    def __init__(self, value: float) -> None:
        self.value = value

    def run(self, sample):
        return np.full(sample.gt_depth.shape, self.value, np.float64), None


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.parametrize("value, message", [(float("nan"), "gave no depth on any of the"),
                                            (1e300, "metrics are not finite")])
def test_a_method_that_gives_nothing_or_absurd_depth_fails_the_frame(tmp_path, monkeypatch, value, message):
    monkeypatch.setattr(runner, "build_method", lambda spec: _Constant(value))
    summary = evaluate(make_samples(2), [NEAREST], tmp_path, progress=False)
    assert set(summary.failures) == {"frame0", "frame1"} and message in summary.failures["frame0"]
    assert not list((tmp_path / "frames").glob("*/nearest.json"))


def test_fusion_radius_without_fusion_is_refused(tmp_path, capsys):
    from vpp4dc.completion.methods import method_from_flags

    with pytest.raises(InputError, match="--fusion-radius 3 applies with --fusion"):
        method_from_flags(fusion_radius=3.0)
    assert method_from_flags(fusion="linear", fusion_radius=3.0).fusion == {"method": "linear", "radius": 3.0}
    arrays = plane_frame_files(tmp_path / "data")
    assert arrays["image"].shape == (48, 80, 3)
    rc = main(["complete", "--image", str(tmp_path / "data" / "image" / "frame0.png"), "--sparse",
               str(tmp_path / "data" / "sparse" / "frame0.png"), "--focal", "100", "--baseline", "0.2",
               "--matcher", "sgm", "--fusion-radius", "3", "-o", str(tmp_path / "out")])
    assert rc == 1 and "--fusion-radius 3 applies with --fusion" in capsys.readouterr().err
    assert not (tmp_path / "out" / "frame0_depth.png").exists()
