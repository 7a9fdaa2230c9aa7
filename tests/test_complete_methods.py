"""``complete`` takes the method descriptions of ``eval`` (baselines too), and writes a KITTI
submission folder for the benchmark's selection folders."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vpp4dc.cli import main
from vpp4dc.completion.methods import build_method, described_method
from vpp4dc.errors import InputError
from vpp4dc.io import write_depth, write_image


def scene(seed: int, h: int = 24, w: int = 32) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    gt = np.round(rng.uniform(5, 30, size=(h, w)) * 256).astype(np.float32) / 256
    sparse = np.zeros_like(gt)
    sparse[1::4, 2::5] = gt[1::4, 2::5]
    return rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8), sparse, gt


def one_frame(tmp_path: Path) -> tuple[Path, Path, np.ndarray, np.ndarray]:
    image, sparse, _ = scene(0)
    write_image(tmp_path / "rgb.png", image)
    write_depth(tmp_path / "sparse.png", sparse)
    return tmp_path / "rgb.png", tmp_path / "sparse.png", image, sparse


@pytest.mark.parametrize("name", ["nearest", "linear", "ip_basic"])
def test_complete_one_frame_with_a_baseline_method(tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str]):
    rgb, sparse_png, image, sparse = one_frame(tmp_path)
    out = tmp_path / "out"
    # no --baseline and no camera: an interpolation needs neither
    assert main(["complete", "--image", str(rgb), "--sparse", str(sparse_png), "--method", name, "-o", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["method"]["baseline"] == name and summary["hints"] == int((sparse > 0).sum())
    expected, _ = build_method(name).complete(image, sparse)
    np.testing.assert_array_equal(np.load(out / "rgb_depth.npy"), np.nan_to_num(expected.astype(np.float32)))
    assert (out / "rgb_depth.png").is_file() and (out / "rgb_depth_color.png").is_file()


def test_complete_method_vpp_description_equals_the_flags(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    rgb, sparse_png, _, _ = one_frame(tmp_path)
    common = ["complete", "--image", str(rgb), "--sparse", str(sparse_png), "--focal", "30", "--baseline", "2"]
    assert main(common + ["--method", "vpp:sgm:random", "-o", str(tmp_path / "a")]) == 0
    assert json.loads(capsys.readouterr().out)["method"]["matcher"] == "sgm"
    assert main(common + ["--matcher", "sgm", "--pattern", "random", "-o", str(tmp_path / "b")]) == 0
    np.testing.assert_array_equal(np.load(tmp_path / "a" / "rgb_depth.npy"), np.load(tmp_path / "b" / "rgb_depth.npy"))
    js = '{"matcher": "sgm", "pattern": "random", "baseline_m": 2.0}'  # JSON with its own baseline: no --baseline
    assert main(["complete", "--image", str(rgb), "--sparse", str(sparse_png), "--focal", "30", "--method", js,
                 "-o", str(tmp_path / "c")]) == 0
    np.testing.assert_array_equal(np.load(tmp_path / "c" / "rgb_depth.npy"), np.load(tmp_path / "b" / "rgb_depth.npy"))


def test_complete_method_refuses_flags_beside_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    rgb, sparse_png, _, _ = one_frame(tmp_path)
    base = ["complete", "--image", str(rgb), "--sparse", str(sparse_png), "-o", str(tmp_path / "o")]
    cases = [
        (["--method", "nearest", "--matcher", "sgm"], "describes the whole method; drop --matcher"),
        (["--method", "vpp:sgm", "--pattern", "rgb", "--seed", "3", "--baseline", "0.5", "--focal", "30"],
         "drop --pattern, --seed"),
        (["--method", "nearest", "--baseline", "0.5"], "--baseline applies to VPP methods"),
        (["--method", "nearst"], "nearst"),
        (["--method", "vpp:"], "vpp:MATCHER"),
        (["--method", "vpp:sgm"], "--baseline"),
    ]
    for extra, message in cases:
        assert main(base + extra) == 1
        assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").glob("*_depth*"))
    with pytest.raises(InputError, match="drop --fusion"):
        described_method("linear", {"fusion": "nearest"})


def folder_dataset(root: Path, n: int = 2) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    made = {}
    for i in range(n):
        image, sparse, gt = scene(i)
        write_image(root / "image" / f"f{i}.png", image)
        write_depth(root / "sparse" / f"f{i}.png", sparse)
        write_depth(root / "gt" / f"f{i}.png", gt)
        made[f"f{i}"] = (image, sparse)
    (root / "intrinsics.txt").write_text("30 0 16\n0 30 12\n0 0 1\n")
    return made


def test_complete_folder_with_a_baseline_method_and_resume(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    made = folder_dataset(tmp_path / "data")
    out = tmp_path / "out"
    args = ["complete", "--input-folder", str(tmp_path / "data"), "--kind", "folder", "--method", "ip_basic",
            "-o", str(out), "--quiet"]
    assert main(args) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["computed"] == 2 and not first["failures"]
    for name, (image, sparse) in made.items():
        expected, _ = build_method("ip_basic").complete(image, sparse)
        np.testing.assert_allclose(np.load(out / f"{name}_depth.npy"), expected, atol=1e-6)
    assert json.loads((out / "config.json").read_text())["method"]["kind"] == "baseline"
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 2
    other = args[:6] + ["nearest"] + args[7:]
    assert main(other) == 1  # another method: refused, naming it, instead of mixing outputs
    assert "another method" in capsys.readouterr().err


# --------------------------------------------------------------------------- KITTI submission

K_LINE = "721.5377 0 596.5593 0 721.5377 149.854 0 0 1\n"


def kitti_selection(root: Path, frames: list[str], *, test: bool) -> None:
    drive = "2011_09_26_drive_0002_sync"
    h, w = 352, 1216
    for i, frame in enumerate(frames):
        rng = np.random.default_rng(i)
        names = ({k: frame for k in ("image", "velodyne_raw", "groundtruth_depth")} if test else
                 {k: f"{drive}_{k}_{frame}_image_02" for k in ("image", "velodyne_raw", "groundtruth_depth")})
        velo = np.zeros((h, w), np.float32)
        velo[120::6, 3::7] = np.round(rng.uniform(4, 90, size=velo[120::6, 3::7].shape) * 256) / 256
        write_image(root / "image" / f"{names['image']}.png", rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
        write_depth(root / "velodyne_raw" / f"{names['velodyne_raw']}.png", velo)
        if not test:
            gt = np.zeros((h, w), np.float32)
            gt[130::3, ::2] = 20.0
            write_depth(root / "groundtruth_depth" / f"{names['groundtruth_depth']}.png", gt)
        (root / "intrinsics").mkdir(parents=True, exist_ok=True)
        (root / "intrinsics" / f"{names['image']}.txt").write_text(K_LINE)


def test_complete_kitti_test_split_writes_a_submission_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    test = tmp_path / "depth_selection" / "test_depth_completion_anonymous"
    kitti_selection(test, ["0000000000", "0000000001"], test=True)
    out = tmp_path / "out"
    args = ["complete", "--input-folder", str(test), "--method", "nearest", "-o", str(out), "--quiet"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    sub = out / "submission"
    assert summary["submission"]["folder"] == str(sub) and summary["submission"]["files"] == 2
    assert sorted(p.name for p in sub.iterdir()) == ["0000000000.png", "0000000001.png"]  # named as the inputs
    for name in ("0000000000", "0000000001"):
        raw = cv2.imread(str(sub / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16 and raw.shape == (352, 1216)  # the input's size, uint16
        depth = np.load(out / f"{name}_depth.npy")
        np.testing.assert_array_equal(raw, np.clip(np.round(depth.astype(np.float64) * 256), 0, 65535))
        assert raw.min() > 0  # nearest is dense: no pixel left for the devkit's fill
    (sub / "0000000001.png").unlink()  # resume: the missing submission file makes its frame incomplete
    assert main(args) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["computed"] == 1 and again["skipped"] == 1 and (sub / "0000000001.png").is_file()


def test_complete_val_selection_names_the_submission_as_the_ground_truth(tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]):
    val = tmp_path / "val_selection_cropped"
    kitti_selection(val, ["0000000005"], test=False)
    assert main(["complete", "--input-folder", str(val), "--method", "linear", "-o", str(tmp_path / "o"),
                 "--quiet"]) == 0
    capsys.readouterr()
    assert [p.name for p in (tmp_path / "o" / "submission").iterdir()] == [
        "2011_09_26_drive_0002_sync_groundtruth_depth_0000000005_image_02.png"]  # as evaluate_depth opens it
    assert main(["complete", "--input-folder", str(val), "--method", "linear", "-o", str(tmp_path / "p"),
                 "--dataset-options", '{"crop": "paper"}', "--quiet"]) == 0
    assert "no KITTI submission folder: crop 'paper'" in capsys.readouterr().err
    assert not (tmp_path / "p" / "submission").exists()


def test_complete_folder_frame_a_baseline_cannot_fill_fails_alone(tmp_path: Path):
    from vpp4dc.completion.methods import MethodSpec
    from vpp4dc.datasets.embedded import Sample
    from vpp4dc.geometry.camera import Intrinsics
    from vpp4dc.runs.folder import complete_folder

    K = Intrinsics(fx=30.0, fy=30.0, cx=16.0, cy=12.0)
    image, sparse, gt = scene(0)
    good = Sample(name="good", image=image, sparse_depth=sparse, gt_depth=gt, intrinsics=K, baseline=1.0)
    empty = Sample(name="empty", image=image, sparse_depth=np.zeros_like(sparse), gt_depth=gt, intrinsics=K,
                   baseline=1.0)
    summary = complete_folder([good, empty], MethodSpec.parse("nearest"), tmp_path / "out", progress=False)
    assert summary.computed == 1 and list(summary.failures) == ["empty"]
    assert not (tmp_path / "out" / "empty_depth.png").exists()  # never an all-zero depth file
    assert "empty" in json.loads((tmp_path / "out" / "empty_error.json").read_text())["frame"]
