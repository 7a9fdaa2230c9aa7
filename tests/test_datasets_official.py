"""Dataset readers on miniature trees in the benchmarks' own layouts (KITTI DC, NYU v2 .h5, DDAD devkit).

Every tree is built by the tests in a temporary folder, with the official names and nesting;
the tests that start from the real ../shared/data frames skip when those are absent.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from vpp4dc.datasets import (
    DDAD,
    KittiDC,
    NYUv2,
    detect_kind,
    open_dataset,
    submission_paths,
    write_submission,
)
from vpp4dc.datasets.ddad_devkit import pose_matrix
from vpp4dc.datasets.nyu_h5 import NYU_K
from vpp4dc.errors import DataFileError, InputError, MissingFileError
from vpp4dc.geometry.camera import Extrinsics, Intrinsics
from vpp4dc.geometry.conversions import project_points
from vpp4dc.io import read_depth, read_image, write_depth, write_image

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def needs_data(*parts: str) -> pytest.MarkDecorator:
    path = SHARED_DATA.joinpath(*parts)
    return pytest.mark.skipif(not path.exists(), reason=f"needs ../shared/data/{'/'.join(parts)} (not present here)")


def textured(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(h, w, 3), dtype=np.uint8)


# --------------------------------------------------------------------------- KITTI DC selection folders

DRIVE = "2011_09_26_drive_0002_sync"
SEL_K = "721.5377 0 596.5593 0 721.5377 149.854 0 0 1\n"  # one line, 9 numbers, as the devkit ships


def kitti_depths(h: int, w: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A semi-dense ground truth and a sparser 'velodyne' map (not a subset of the GT)."""
    rng = np.random.default_rng(seed)
    gt = np.zeros((h, w), np.float32)
    gt[h // 3 :: 2, ::3] = rng.uniform(5, 80, size=gt[h // 3 :: 2, ::3].shape).astype(np.float32)
    velo = np.zeros((h, w), np.float32)
    velo[h // 3 :: 7, 1::5] = rng.uniform(5, 80, size=velo[h // 3 :: 7, 1::5].shape).astype(np.float32)
    return np.round(gt * 256) / 256, np.round(velo * 256) / 256


def make_selection(root: Path, frames: list[str], *, test: bool = False, size: tuple[int, int] = (1216, 352)) -> dict:
    """A val_selection_cropped (or, ``test``, test_depth_completion_anonymous) folder; returns the arrays."""
    w, h = size
    made = {}
    for i, frame in enumerate(frames):
        if test:
            img_n = velo_n = gt_n = k_n = frame
        else:
            img_n = f"{DRIVE}_image_{frame}_image_02"
            velo_n = f"{DRIVE}_velodyne_raw_{frame}_image_02"
            gt_n = f"{DRIVE}_groundtruth_depth_{frame}_image_02"
            k_n = img_n
        image = textured(h, w, i)
        gt, velo = kitti_depths(h, w, i)
        write_image(root / "image" / f"{img_n}.png", image)
        write_depth(root / "velodyne_raw" / f"{velo_n}.png", velo)
        if not test:
            write_depth(root / "groundtruth_depth" / f"{gt_n}.png", gt)
        (root / "intrinsics").mkdir(parents=True, exist_ok=True)
        (root / "intrinsics" / f"{k_n}.txt").write_text(SEL_K)
        made[frame] = (image, gt, velo)
    return made


def test_kitti_val_selection_cropped_is_read_by_name_with_velodyne_hints(tmp_path: Path):
    val = tmp_path / "depth_selection" / "val_selection_cropped"
    made = make_selection(val, ["0000000005", "0000000010"])
    assert detect_kind(val) == "kitti_dc"
    for ds in (open_dataset(val), open_dataset(val, "kitti_dc"), KittiDC(val)):
        assert ds.names() == [f"{DRIVE}_0000000005_image_02", f"{DRIVE}_0000000010_image_02"]
    s = KittiDC(val)[f"{DRIVE}_0000000010_image_02"]
    image, gt, velo = made["0000000010"]
    assert s.image.shape == (352, 1216, 3) and np.array_equal(s.image, image)
    assert np.array_equal(s.gt_depth, gt) and np.array_equal(s.sparse_depth, velo)  # real LiDAR, not GT samples
    assert s.sampling is None and s.info["hints_from"].startswith("velodyne_raw/")
    assert (s.intrinsics.fx, s.intrinsics.cx, s.intrinsics.cy) == pytest.approx((721.5377, 596.5593, 149.854))
    paper = KittiDC(val, crop="paper")[1]
    assert paper.image.shape == (240, 1216, 3) and paper.intrinsics.cy == pytest.approx(149.854 - 112)
    assert np.array_equal(paper.sparse_depth, velo[112:])
    sampled = KittiDC(val, use_velodyne=False)[1]
    assert sampled.sampling is not None and np.all(gt[sampled.sparse_depth > 0] > 0)


def test_kitti_selection_errors_name_the_problem(tmp_path: Path):
    sel = tmp_path / "depth_selection"
    val = sel / "val_selection_cropped"
    make_selection(val, ["0000000005", "0000000010"])
    make_selection(sel / "test_depth_completion_anonymous", ["0000000000"], test=True)
    with pytest.raises(DataFileError, match="depth_selection folder; open one of.*val_selection_cropped"):
        open_dataset(sel)
    with pytest.raises(InputError, match="split"):
        KittiDC(val, split="val")
    (val / "intrinsics" / f"{DRIVE}_image_0000000010_image_02.txt").unlink()
    ds = KittiDC(val)  # the frame is listed; loading it fails, naming the file (eval records it and goes on)
    assert len(ds) == 2 and ds[0].image.shape == (352, 1216, 3)
    with pytest.raises(MissingFileError, match="intrinsics: no file for frame '2011_09_26_drive_0002_sync_0000000010"):
        ds[1]
    (val / "intrinsics" / f"{DRIVE}_image_0000000010_image_02.txt").write_text("1 2 3")
    with pytest.raises(DataFileError, match="found 3 number"):
        KittiDC(val)[1]
    (val / "groundtruth_depth" / f"{DRIVE}_groundtruth_depth_0000000005_image_02.png").unlink()
    with pytest.raises(MissingFileError, match="groundtruth_depth: no file for frame '.*0000000005_image_02'"):
        KittiDC(val)[0]
    write_depth(val / "groundtruth_depth" / f"{DRIVE}_groundtruth_depth_0000000005_image_02.png", np.ones((352, 1216)))
    (val / "image" / f"{DRIVE}_image_0000000005_image_02.png").unlink()
    with pytest.raises(MissingFileError, match="image: no file for frame '.*0000000005_image_02'"):
        KittiDC(val)[0]
    renamed = tmp_path / "renamed"
    make_selection(renamed, ["0000000001"])
    for p in (renamed / "velodyne_raw").iterdir():
        p.rename(p.with_name("x" + p.name))
    with pytest.raises(DataFileError, match="no frame has all its files"):
        KittiDC(renamed)
    other = tmp_path / "other"
    make_selection(other, ["0000000001"], size=(1216, 300))
    with pytest.raises(DataFileError, match="1216x352.*1216x300"):
        KittiDC(other)[0]


def test_kitti_test_split_writes_a_submission_folder(tmp_path: Path):
    test = tmp_path / "test_depth_completion_anonymous"
    made = make_selection(test, ["0000000000", "0000000001"], test=True)
    ds = open_dataset(test)
    assert isinstance(ds, KittiDC) and ds.names() == ["0000000000", "0000000001"]
    s = ds[0]
    assert not s.gt_depth.any() and np.array_equal(s.sparse_depth, made["0000000000"][2])
    assert s.sampling is None and "test split" in s.info["ground_truth"]
    assert KittiDC(test, use_velodyne=False)[0].sampling is None  # nothing else to take hints from
    out = tmp_path / "submission"
    paths = submission_paths({n: ds[n].info["velodyne_raw"] for n in ds.names()}, out)
    assert paths == {"0000000000": out / "0000000000.png", "0000000001": out / "0000000001.png"}
    pred = np.full((352, 1216), 12.3456, np.float64)
    pred[0, 0], pred[0, 1], pred[0, 2], pred[0, 3] = 0.0, np.nan, 300.0, 0.001
    write_submission(pred, paths["0000000000"], shape=s.gt_depth.shape)
    raw = cv2.imread(str(paths["0000000000"]), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (352, 1216)
    assert raw[5, 5] == round(12.3456 * 256) and raw[0, 0] == 0 and raw[0, 1] == 0
    assert raw[0, 2] == 65535 and raw[0, 3] == 1  # clipped, and a valid depth never becomes "missing"
    assert sorted(p.name for p in out.iterdir()) == ["0000000000.png"]
    with pytest.raises(InputError, match="1216x352"):
        write_submission(np.ones((10, 10)), out / "x.png", shape=(352, 1216))
    with pytest.raises(InputError, match="both write 0000000000.png"):
        submission_paths([("a", "x/0000000000.png"), ("b", "y/0000000000.png")], out)


# --------------------------------------------------------------------------- KITTI DC train / val trees

CALIB = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
P_rect_03: 7.000000e+02 0.000000e+00 6.000000e+02 -3.395242e+02 0.000000e+00 7.000000e+02 1.700000e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
"""


def make_depth_trees(base: Path) -> None:
    """data_depth_velodyne + data_depth_annotated ({train,val}) + raw images with calibration."""
    h, w = 375, 1242
    for split, drive, frames in (("train", "2011_09_26_drive_0001_sync", ["0000000005"]),
                                 ("val", "2011_09_26_drive_0002_sync", ["0000000005", "0000000006", "0000000007"])):
        for cam in ("image_02", "image_03"):
            for i, f in enumerate(frames):
                gt, velo = kitti_depths(h, w, i)
                write_depth(base / "data_depth_velodyne" / split / drive / "proj_depth" / "velodyne_raw" / cam / f"{f}.png", velo)
                if f != "0000000007":  # the annotated tree lacks the drive's last frames
                    write_depth(base / "data_depth_annotated" / split / drive / "proj_depth" / "groundtruth" / cam / f"{f}.png", gt)
                write_image(base / "2011_09_26" / drive / cam / "data" / f"{f}.png", textured(h, w, i))
    (base / "2011_09_26" / "calib_cam_to_cam.txt").write_text(CALIB)


def test_kitti_train_val_trees_with_raw_images_and_calibration(tmp_path: Path):
    make_depth_trees(tmp_path)
    velo_root = tmp_path / "data_depth_velodyne"
    assert detect_kind(velo_root) == "kitti_dc"
    ds = open_dataset(velo_root)  # both splits: val by default
    drive = "2011_09_26_drive_0002_sync"
    assert ds.names() == [f"{drive}_0000000005_image_02", f"{drive}_0000000005_image_03",
                          f"{drive}_0000000006_image_02", f"{drive}_0000000006_image_03"]
    s = ds[f"{drive}_0000000006_image_02"]
    _, gt, velo = (None, *kitti_depths(375, 1242, 1))
    assert s.image.shape == (352, 1216, 3) and s.sampling is None
    assert np.array_equal(s.sparse_depth, velo[23:, 13:1229]) and np.array_equal(s.gt_depth, gt[23:, 13:1229])
    assert (s.intrinsics.fx, s.intrinsics.cx, s.intrinsics.cy) == pytest.approx((721.5377, 609.5593 - 13, 172.854 - 23))
    s3 = ds[f"{drive}_0000000005_image_03"]
    assert (s3.intrinsics.fx, s3.intrinsics.cx) == pytest.approx((700.0, 600.0 - 13))  # P_rect_03
    assert KittiDC(velo_root, split="train").names() == ["2011_09_26_drive_0001_sync_0000000005_image_02",
                                                         "2011_09_26_drive_0001_sync_0000000005_image_03"]
    # the annotated tree, one split or one drive opens the same frames
    assert KittiDC(tmp_path / "data_depth_annotated").names() == ds.names()
    assert KittiDC(velo_root / "val" / drive).names() == ds.names()
    with pytest.raises(InputError, match="split"):
        KittiDC(velo_root, split="test")
    (tmp_path / "2011_09_26" / "calib_cam_to_cam.txt").unlink()
    with pytest.raises(DataFileError, match="calib_cam_to_cam.txt"):
        ds[0]
    assert KittiDC(velo_root, intrinsics=Intrinsics(700, 700, 600, 180))[0].intrinsics.cx == pytest.approx(587)
    (tmp_path / "2011_09_26" / drive / "image_02" / "data" / "0000000006.png").unlink()
    with pytest.raises(MissingFileError, match="no raw KITTI image for frame 0000000006 of image_02"):
        KittiDC(velo_root)[f"{drive}_0000000006_image_02"]
    shutil.rmtree(tmp_path / "2011_09_26" / drive)
    with pytest.raises(DataFileError, match="no raw KITTI image.*raw_root="):
        KittiDC(velo_root)


# --------------------------------------------------------------------------- NYU v2 .h5

needs_h5py = pytest.mark.skipif(importlib.util.find_spec("h5py") is None,
                                reason="the NYU .h5 readers need h5py (pip install 'vpp4dc[h5]')")


def nyu_arrays(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, size=(480, 640, 3), dtype=np.uint8)
    depth = rng.uniform(0.7, 8.0, size=(480, 640)).astype(np.float32)
    return rgb, depth


def write_h5(path: Path, rgb: np.ndarray, depth: np.ndarray) -> None:
    import h5py

    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f["rgb"] = rgb.transpose(2, 0, 1)  # 3x480x640 as the sparse-to-dense files store it
        f["depth"] = depth


@needs_h5py
def test_nyu_h5_tree_with_the_paper_protocol(tmp_path: Path):
    root = tmp_path / "nyudepthv2"
    write_h5(root / "train" / "basement_0001a" / "00001.h5", *nyu_arrays(0))
    write_h5(root / "val" / "official" / "00001.h5", *nyu_arrays(1))
    write_h5(root / "val" / "official" / "00002.h5", *nyu_arrays(2))
    assert detect_kind(root) == "nyu"
    ds = open_dataset(root)
    assert isinstance(ds, NYUv2) and ds.names() == ["official_00001", "official_00002"]  # val by default
    s = ds[0]
    rgb, depth = nyu_arrays(1)
    assert s.image.shape == (228, 304, 3) and s.gt_depth.shape == (228, 304)
    half = cv2.resize(depth, (320, 240), interpolation=cv2.INTER_NEAREST)
    assert np.array_equal(s.gt_depth, half[6:234, 8:312])
    assert np.array_equal(s.image, cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_AREA)[6:234, 8:312])
    assert (s.sparse_depth > 0).sum() == 500 and s.sampling.count == 500 and s.sampling.seed == 0
    assert np.array_equal(s.sparse_depth, ds[0].sparse_depth)  # seeded
    assert s.intrinsics == NYU_K.scaled(0.5).cropped(8, 6) and s.intrinsics.fx == pytest.approx(NYU_K.fx / 2)
    assert NYUv2(root, split="train").names() == ["basement_0001a_00001"]
    one = root / "val" / "official" / "00002.h5"
    assert detect_kind(one) == "nyu" and open_dataset(one).names() == ["official_00002"]
    full = NYUv2(root / "val" / "official", protocol="full", count=100)[0]
    assert full.image.shape == (480, 640, 3) and np.array_equal(full.gt_depth, depth)
    assert (full.sparse_depth > 0).sum() == 100 and full.intrinsics == NYU_K
    with pytest.raises(InputError, match="split"):
        NYUv2(root, split="test")


@needs_h5py
def test_nyu_labeled_mat_is_transposed_from_matlab_order(tmp_path: Path):
    rgb, depth = nyu_arrays(3)
    rgb[10, 600], depth[400, 20] = (1, 2, 3), 9.5
    import h5py

    mat = tmp_path / "nyu_depth_v2_labeled.mat"
    with h5py.File(mat, "w") as f:  # MATLAB v7.3 stores column-major: (N, 3, 640, 480), (N, 640, 480)
        f["images"] = np.stack([rgb.transpose(2, 1, 0)] * 2)
        f["depths"] = np.stack([depth.T] * 2)
    for root in (mat, tmp_path):
        assert detect_kind(root) == "nyu"
        ds = open_dataset(root, protocol="full")
        assert ds.names() == ["labeled_0000", "labeled_0001"]
        s = ds[1]
        assert tuple(s.image[10, 600]) == (1, 2, 3) and s.gt_depth[400, 20] == pytest.approx(9.5)
        assert np.array_equal(s.image, rgb) and np.array_equal(s.gt_depth, depth)


@needs_h5py
def test_nyu_h5_errors_name_the_file_and_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    import h5py

    bad = tmp_path / "scene" / "00001.h5"
    bad.parent.mkdir()
    with h5py.File(bad, "w") as f:
        f["image"] = np.zeros((3, 480, 640), np.uint8)
    with pytest.raises(DataFileError, match="00001.h5.*'rgb' and 'depth'"):
        NYUv2(tmp_path)[0]
    with h5py.File(bad, "w") as f:
        f["rgb"] = np.zeros((3, 480, 640), np.uint8)
        f["depth"] = np.zeros((240, 320), np.float32)
    with pytest.raises(DataFileError, match="'depth' must be float .* matching rgb"):
        NYUv2(tmp_path)[0]
    bad.write_bytes(b"not hdf5")
    with pytest.raises(DataFileError, match="00001.h5"):
        NYUv2(tmp_path)[0]
    (tmp_path / "nyu_depth_v2_labeled.mat").write_bytes(b"MATLAB 5.0 MAT-file")
    with pytest.raises(DataFileError, match="not the NYU labelled file"):
        NYUv2(tmp_path / "nyu_depth_v2_labeled.mat")
    monkeypatch.setitem(sys.modules, "h5py", None)
    with pytest.raises(DataFileError, match=r"pip install 'vpp4dc\[h5\]'"):
        NYUv2(tmp_path / "scene")[0]


@needs_h5py
@needs_data("nyu_v2")
def test_real_nyu_frames_as_h5_match_the_folder_reader(tmp_path: Path):
    src = SHARED_DATA / "nyu_v2"
    for frame in sorted(p for p in src.iterdir() if p.is_dir()):
        write_h5(tmp_path / "val" / "official" / f"{frame.name}.h5", read_image(frame / "rgb.jpg"),
                 read_depth(frame / "depth.png", format="mm"))
    ref, ds = open_dataset(src), open_dataset(tmp_path)
    assert len(ds) == len(ref) == 2
    for a, b in zip(ds, ref):
        assert np.array_equal(a.image, b.image) and np.array_equal(a.gt_depth, b.gt_depth)
        assert np.array_equal(a.sparse_depth, b.sparse_depth)  # same protocol, same seeded hints
        assert a.intrinsics.fx == pytest.approx(b.intrinsics.fx, abs=1e-3)


# --------------------------------------------------------------------------- DDAD devkit scenes


def quat(m: np.ndarray) -> dict:
    """A DGP pose dict from a 4x4 (rotation matrix -> quaternion, w >= 0)."""
    r = m[:3, :3]
    w = np.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    t = m[:3, 3]
    return {"rotation": {"qw": w, "qx": x, "qy": y, "qz": z}, "translation": {"x": t[0], "y": t[1], "z": t[2]}}


# LiDAR x forward, y left, z up; the camera (z forward, x right, y down) at the LiDAR's origin.
CAM_FROM_LIDAR = np.array([[0, -1, 0, 0.0], [0, 0, -1, 0.0], [1, 0, 0, 0.0], [0, 0, 0, 1.0]])


def make_synthetic_scene(folder: Path, *, n: int = 3, slope: float = 0.0) -> None:
    """A devkit scene: 3 samples, the vehicle moving 1 m forward per sample towards a wall at x = 12 m
    (``slope``: the wall at x = 12 + slope * y, so its depth varies)."""
    cam_to_vehicle = np.linalg.inv(CAM_FROM_LIDAR)  # LiDAR = vehicle frame
    calib = {"names": ["LIDAR", "CAMERA_01", "CAMERA_05"],
             "intrinsics": [{"fx": 0, "fy": 0, "cx": 0, "cy": 0, "skew": 0},
                            {"fx": 50, "fy": 50, "cx": 29.5, "cy": 19.5, "skew": 0},
                            {"fx": 25, "fy": 25, "cx": 29.5, "cy": 19.5, "skew": 0}],
             "extrinsics": [quat(np.eye(4)), quat(cam_to_vehicle), quat(cam_to_vehicle)]}
    (folder / "calibration").mkdir(parents=True)
    (folder / "calibration" / "abc123.json").write_text(json.dumps(calib))
    data, samples = [], []
    for i in range(n):
        world_from_vehicle = np.eye(4)
        world_from_vehicle[0, 3] = float(i)
        y, z = np.meshgrid(np.linspace(-4, 4, 9 + 2 * i), np.linspace(-2.5, 2.5, 7))
        pts = np.stack([12.0 - i + slope * y.ravel(), y.ravel(), z.ravel(), np.ones(y.size)], axis=1)
        ts = f"1000{i}"
        write_image(folder / "rgb" / "CAMERA_01" / f"{ts}.jpg", textured(40, 60, i))
        write_image(folder / "rgb" / "CAMERA_05" / f"{ts}.jpg", textured(40, 60, i))
        (folder / "point_cloud" / "LIDAR").mkdir(parents=True, exist_ok=True)
        np.savez(folder / "point_cloud" / "LIDAR" / f"{ts}.npz", data=pts)
        keys = []
        for name, kind, fn, m in (("LIDAR", "point_cloud", f"point_cloud/LIDAR/{ts}.npz", world_from_vehicle),
                                  ("CAMERA_01", "image", f"rgb/CAMERA_01/{ts}.jpg", world_from_vehicle @ cam_to_vehicle),
                                  ("CAMERA_05", "image", f"rgb/CAMERA_05/{ts}.jpg", world_from_vehicle @ cam_to_vehicle)):
            key = f"{name}-{i}"
            keys.append(key)
            data.append({"key": key, "id": {"name": name, "index": "0"},
                         "datum": {kind: {"filename": fn, "pose": quat(m)}}})
        samples.append({"calibration_key": "abc123", "datum_keys": keys})
    (folder / "scene_5f3e.json").write_text(json.dumps({"data": data, "samples": samples}))


def test_ddad_devkit_scene_projects_lidar_with_the_calibration(tmp_path: Path):
    root = tmp_path / "ddad_train_val"
    make_synthetic_scene(root / "000000")
    assert detect_kind(root) == detect_kind(root / "000000") == "ddad"
    ds = open_dataset(root)
    assert isinstance(ds, DDAD) and ds.names() == ["000000_CAMERA_01_0000", "000000_CAMERA_01_0001", "000000_CAMERA_01_0002"]
    s = ds[1]
    union = np.maximum(s.sparse_depth, s.gt_depth)
    assert set(np.unique(union[union > 0])) == {11.0}  # the wall, 12 - 1 m ahead of this sample's LiDAR
    assert s.sampling.method == "holdout" and not np.any((s.sparse_depth > 0) & (s.gt_depth > 0))
    assert s.intrinsics == Intrinsics(50, 50, 29.5, 19.5)
    wide = DDAD(root, camera="CAMERA_05")[1]  # another camera, its own K
    wide_union = np.maximum(wide.sparse_depth, wide.gt_depth)
    assert wide.intrinsics.fx == 25 and set(np.unique(wide_union[wide_union > 0])) == {11.0}
    assert np.ptp(np.flatnonzero(wide_union.any(axis=0))) < np.ptp(np.flatnonzero(union.any(axis=0)))  # half the focal
    acc = DDAD(root, gt="accumulated")[1]  # sweeps 0, 1, 2 moved into sample 1 with the world poses
    assert np.array_equal(acc.sparse_depth, union)
    assert set(np.unique(acc.gt_depth[acc.gt_depth > 0])) == {11.0} and (acc.gt_depth > 0).sum() > (union > 0).sum()
    assert acc.info["sweeps"] == 3
    two = DDAD(root, gt="accumulated", sweeps=2)[0]
    assert two.info["sweeps"] == 2
    with pytest.raises(InputError, match="sweeps"):
        DDAD(root, sweeps=1)
    with pytest.raises(DataFileError, match="no sample holds both 'CAMERA_09' and 'LIDAR' \\(sensors in this scene: CAMERA_01, CAMERA_05, LIDAR\\)"):
        DDAD(root, camera="CAMERA_09")
    (root / "000000" / "calibration" / "abc123.json").write_text("{not json")
    with pytest.raises(DataFileError, match="abc123.json.*not valid JSON"):
        DDAD(root)


def test_ddad_pose_matrix_and_errors():
    m = pose_matrix({"rotation": {"qw": 0.5, "qx": 0.5, "qy": 0.5, "qz": 0.5},
                     "translation": {"x": 1, "y": 2, "z": 3}}, "here")
    assert np.allclose(m[:3, :3], [[0, 0, 1], [1, 0, 0], [0, 1, 0]]) and np.allclose(m[:3, 3], [1, 2, 3])
    with pytest.raises(DataFileError, match="here.*qw"):
        pose_matrix({"rotation": {}, "translation": {}}, "here")
    with pytest.raises(DataFileError, match="degenerate"):
        pose_matrix({"rotation": {"qw": 0, "qx": 0, "qy": 0, "qz": 0}, "translation": {"x": 0, "y": 0, "z": 0}}, "x")


def make_shared_scene(dst: Path) -> None:
    """The ../shared/data/ddad_like log back in the devkit's layout (scene JSON, calibration, rgb, point_cloud)."""
    src = SHARED_DATA / "ddad_like"
    scene = json.loads((src / "_scene_01_metadata" / "scene.json").read_text())
    (dst / "calibration").mkdir(parents=True)
    key = scene["samples"][0]["calibration_key"]
    shutil.copy(src / "_scene_01_metadata" / "calibration.json", dst / "calibration" / f"{key}.json")
    (dst / f"scene_{key[:8]}.json").write_text(json.dumps(scene))
    for i in range(3):
        meta = json.loads((src / f"scene_01_frame{i}" / "meta.json").read_text())
        for cam in ("CAMERA_01", "CAMERA_05", "CAMERA_06"):  # only CAMERA_01 is shared: reuse its pixels
            target = dst / meta["image_file"].replace("CAMERA_01", cam)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src / f"scene_01_frame{i}" / "rgb_CAMERA_01.jpg", target)
        (dst / meta["lidar_file"]).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(src / f"scene_01_frame{i}" / "lidar_points.npz", dst / meta["lidar_file"])


@needs_data("ddad_like", "_scene_01_metadata")
def test_real_ddad_log_in_the_devkit_layout(tmp_path: Path):
    scene = tmp_path / "scene_01"
    make_shared_scene(scene)
    src = SHARED_DATA / "ddad_like"
    assert detect_kind(scene) == "ddad"
    ds = open_dataset(scene)
    assert ds.names() == ["scene_01_CAMERA_01_0000", "scene_01_CAMERA_01_0001", "scene_01_CAMERA_01_0002"]
    for i, s in enumerate(ds):
        ref = read_depth(src / f"scene_01_frame{i}" / "projected_lidar_depth.png")
        union = np.maximum(s.sparse_depth, s.gt_depth)
        assert np.array_equal(union > 0, ref > 0) and np.abs(union - ref).max() <= 1 / 256
    acc = DDAD(scene, gt="accumulated")[1]
    ref_acc = read_depth(src / "scene_01_frame1" / "accumulated_3sweeps_depth.png")
    both = (acc.gt_depth > 0) & (ref_acc > 0)
    assert both.sum() > 0.999 * (ref_acc > 0).sum() and abs(int((acc.gt_depth > 0).sum()) - int((ref_acc > 0).sum())) < 20
    assert np.abs(acc.gt_depth[both] - ref_acc[both]).max() <= 1 / 256
    other = DDAD(scene, camera="CAMERA_05")[0]  # a side camera: its own K and extrinsics
    cal = json.loads((src / "_scene_01_metadata" / "calibration.json").read_text())
    k = cal["intrinsics"][2]
    K = Intrinsics(k["fx"], k["fy"], k["cx"], k["cy"])
    T = np.linalg.inv(pose_matrix(cal["extrinsics"][2], "c")) @ pose_matrix(cal["extrinsics"][0], "l")
    pts = np.load(src / "scene_01_frame0" / "lidar_points.npz")["data"]
    expected = project_points(pts, K, (1216, 1936), Extrinsics.from_matrix(T))
    assert other.intrinsics == K and np.array_equal(np.maximum(other.sparse_depth, other.gt_depth), expected)


# --------------------------------------------------------------------------- detection and eval


def test_unknown_layout_error_lists_the_known_layouts(tmp_path: Path):
    (tmp_path / "stuff").mkdir()
    (tmp_path / "readme.txt").write_text("hi")
    with pytest.raises(DataFileError) as info:
        detect_kind(tmp_path)
    msg = str(info.value)
    for layout in ("val_selection_cropped", "data_depth_velodyne", "nyudepthv2", "scene_*.json", "VOID"):
        assert layout in msg


@pytest.mark.parametrize("layout", ["kitti_selection", "kitti_depth_trees", "nyu_h5", "ddad_devkit"])
def test_eval_runs_unchanged_on_each_official_layout(tmp_path: Path, layout: str):
    from vpp4dc.cli import main

    if layout == "kitti_selection":
        root = tmp_path / "depth_selection" / "val_selection_cropped"
        make_selection(root, ["0000000005"])
    elif layout == "kitti_depth_trees":
        make_depth_trees(tmp_path)
        root = tmp_path / "data_depth_velodyne"
    elif layout == "nyu_h5":
        if importlib.util.find_spec("h5py") is None:
            pytest.skip("the NYU .h5 reader needs h5py (pip install 'vpp4dc[h5]')")
        root = tmp_path / "nyudepthv2"
        write_h5(root / "val" / "official" / "00001.h5", *nyu_arrays(0))
    else:
        root = tmp_path / "ddad_train_val"
        make_synthetic_scene(root / "000000", n=2, slope=0.2)
    out = tmp_path / "eval"
    assert main(["eval", str(root), "--method", "nearest", "--limit", "2", "-o", str(out)]) == 0
    summary = json.loads(next(out.rglob("summary.json")).read_text()) if any(out.rglob("summary.json")) else None
    assert any(out.rglob("*.json")) and (summary is None or not summary.get("failures"))
    if layout == "kitti_selection":  # the paper's protocol, selected
        assert main(["eval", str(root), "--kind", "kitti_dc", "--method", "nearest", "--dataset-options",
                     '{"crop": "paper"}', "-o", str(tmp_path / "eval_paper")]) == 0


def official_trees(base: Path) -> dict[str, Path]:
    """One miniature tree per official layout (the h5 one only with h5py)."""
    trees = {"selection": base / "val_selection_cropped", "depth_trees": base / "kitti" / "data_depth_velodyne",
             "ddad": base / "ddad"}
    make_selection(trees["selection"], ["0000000005"])
    make_depth_trees(base / "kitti")
    shutil.rmtree(base / "kitti" / "data_depth_velodyne" / "train")
    make_synthetic_scene(trees["ddad"] / "000000", n=2)
    if importlib.util.find_spec("h5py") is not None:
        trees["nyu_h5"] = base / "nyudepthv2"
        write_h5(trees["nyu_h5"] / "val" / "official" / "00001.h5", *nyu_arrays(0))
    return trees


def test_corrupt_official_trees_give_clear_errors(tmp_path: Path):
    """Files of every official tree, damaged in turn: a DataFileError / InputError with a message, or a valid sample."""
    pristine = official_trees(tmp_path / "pristine")
    hows = ("truncate", "junk", "empty", "delete")
    for layout, tree in pristine.items():
        files = sorted(p for p in tree.parent.rglob("*") if p.is_file() and tree.parent in p.parents)
        for i, victim_src in enumerate(files[:: max(1, len(files) // 10)]):
            how = hows[i % len(hows)]
            work = tmp_path / f"{layout}_{i}"
            shutil.copytree(tree.parent, work)
            victim = work / victim_src.relative_to(tree.parent)
            data = victim.read_bytes()
            if how == "truncate":
                victim.write_bytes(data[: len(data) // 2])
            elif how == "junk":
                victim.write_bytes(b"\x89PNG junk \x00\xff" * 3)
            elif how == "empty":
                victim.write_bytes(b"")
            else:
                victim.unlink()
            root = work / tree.relative_to(tree.parent)
            try:
                ds = open_dataset(root)
                for name in ds.names():
                    s = ds.load(name)
                    assert s.image.dtype == np.uint8 and s.sparse_depth.shape == s.gt_depth.shape == s.image.shape[:2]
                    assert np.isfinite(s.sparse_depth).all() and (s.sparse_depth >= 0).all()
            except (DataFileError, InputError) as exc:
                assert str(exc), (layout, victim)
            shutil.rmtree(work)
