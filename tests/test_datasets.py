"""Dataset readers (vpp4dc.datasets) on tiny synthetic folders, plus the real ../shared/data frames."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.datasets import (
    DATASET_KINDS,
    DDAD,
    VOID,
    DatasetSample,
    FolderDataset,
    KittiDC,
    Middlebury,
    NYUv2,
    detect_kind,
    open_dataset,
    read_intrinsics_file,
)
from vpp4dc.datasets.kitti_dc import crop_window
from vpp4dc.errors import DataFileError, InputError, MissingFileError
from vpp4dc.io import read_depth, write_depth, write_image, write_pfm
from vpp4dc.datasets.embedded import Sample
from vpp4dc.datasets.hint_sampling import HintSampling, sample_random_hints, sample_scanline_hints

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def needs_data(*parts: str) -> pytest.MarkDecorator:
    path = SHARED_DATA.joinpath(*parts)
    return pytest.mark.skipif(
        not path.exists(), reason=f"needs ../shared/data/{'/'.join(parts)} (not present here)"
    )


# --------------------------------------------------------------------------- helpers


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def write_palette_png(path: Path, index: np.ndarray, palette: list[tuple[int, int, int]]) -> None:
    """An 8-bit palette PNG (colour type 3), which OpenCV cannot write itself."""
    h, w = index.shape
    raw = b"".join(b"\x00" + index[r].astype(np.uint8).tobytes() for r in range(h))
    png = b"\x89PNG\r\n\x1a\n"
    png += _png_chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 3, 0, 0, 0))
    png += _png_chunk(b"PLTE", bytes(v for rgb in palette for v in rgb))
    png += _png_chunk(b"IDAT", zlib.compress(raw))
    png += _png_chunk(b"IEND", b"")
    path.write_bytes(png)


def write_grey8(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.asarray(array, dtype=np.uint8))


def textured(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(h, w, 3), dtype=np.uint8)


KITTI_K = "707.049 0 604.081 0 707.049 180.507 0 0 1\n"


def make_kitti_frame(root: Path, name: str, *, velodyne: bool = False, k_text: str = KITTI_K) -> Path:
    d = root / name
    d.mkdir(parents=True)
    h, w = 375, 1242
    image = np.zeros((h, w, 3), np.uint8)
    image[-5:, :20] = 200
    write_image(d / "image.png", image)
    gt = np.zeros((h, w), np.float32)
    gt[200::3, 13:1229:2] = 20.0  # the semi-dense LiDAR part, inside the benchmark crop
    gt[374, 13] = 12.5  # bottom-left corner of the benchmark crop
    gt[23, 1228] = 40.0  # top-right corner of the benchmark crop
    gt[10, 5] = 7.0  # outside every crop
    write_depth(d / "groundtruth_depth.png", gt)
    if velodyne:
        v = np.zeros((h, w), np.float32)
        v[300, 100] = 9.25
        write_depth(d / "velodyne_raw.png", v)
    (d / "intrinsics.txt").write_text(k_text)
    return d


@pytest.fixture
def kitti_root(tmp_path: Path) -> Path:
    root = tmp_path / "kitti"
    make_kitti_frame(root, "f0")
    make_kitti_frame(root, "f1", velodyne=True, k_text="707.049 0 604.081\n0 707.049 180.507\n0 0 1\n")
    return root


# --------------------------------------------------------------------------- KITTI DC


def test_kitti_benchmark_crop_shapes_units_and_intrinsics(kitti_root: Path):
    ds = KittiDC(kitti_root)
    assert len(ds) == 2 and ds.names() == ["f0", "f1"]
    s = ds["f0"]
    assert isinstance(s, Sample) and isinstance(s, DatasetSample) and s.kind == "kitti_dc"
    assert s.image.shape == (352, 1216, 3) and s.image.dtype == np.uint8
    assert s.gt_depth.shape == s.sparse_depth.shape == (352, 1216)
    assert s.gt_depth.dtype == s.sparse_depth.dtype == np.float32
    assert s.gt_depth[351, 0] == 12.5 and s.gt_depth[0, 1215] == 40.0  # value / 256 round trip
    assert s.intrinsics.cx == pytest.approx(604.081 - 13) and s.intrinsics.cy == pytest.approx(180.507 - 23)
    assert s.intrinsics.fx == pytest.approx(707.049) and s.baseline == 0.54
    assert s.image[-1, 6, 0] == 200 and s.image[-1, 7, 0] == 0  # columns 13.. kept


def test_kitti_paper_and_none_crops(kitti_root: Path):
    p = KittiDC(kitti_root, crop="paper")["f0"]
    assert p.image.shape == (240, 1216, 3) and p.gt_depth[239, 0] == 12.5
    assert p.intrinsics.cy == pytest.approx(180.507 - 135) and p.intrinsics.cx == pytest.approx(591.081)
    n = KittiDC(kitti_root, crop="none")["f0"]
    assert n.image.shape == (375, 1242, 3) and n.gt_depth[10, 5] == 7.0
    assert n.intrinsics.cx == pytest.approx(604.081)
    assert crop_window(1240, 376, "benchmark") == (12, 24, 1216, 352)
    assert crop_window(1242, 375, "paper") == (13, 135, 1216, 240)


def test_kitti_hints_sampled_from_gt_are_seeded_and_recorded(kitti_root: Path):
    a, b = KittiDC(kitti_root, seed=3)["f0"], KittiDC(kitti_root, seed=3)["f0"]
    assert np.array_equal(a.sparse_depth, b.sparse_depth)
    assert a.sampling == HintSampling("random", a.sampling.count, a.sampling.density, 3)
    assert a.sampling.density == pytest.approx(0.2, abs=1e-3)
    again, rec = sample_random_hints(a.gt_depth, density=0.2, seed=3)
    assert np.array_equal(again, a.sparse_depth) and rec == a.sampling  # reproducible from the record
    hit = a.sparse_depth > 0
    assert np.array_equal(a.sparse_depth[hit], a.gt_depth[hit])
    c = KittiDC(kitti_root, seed=4)["f0"]
    assert not np.array_equal(a.sparse_depth, c.sparse_depth)
    assert KittiDC(kitti_root, count=50)["f0"].sampling.count == 50
    sl = KittiDC(kitti_root, hints="scanlines", lines=16)["f0"]
    assert sl.sampling.method == "scanlines" and sl.sampling.count > 0


def test_kitti_velodyne_is_the_sparse_input(kitti_root: Path):
    s = KittiDC(kitti_root)["f1"]
    assert s.sampling is None and s.info["hints_from"] == "velodyne_raw.png"
    assert (s.sparse_depth > 0).sum() == 1 and s.sparse_depth[300 - 23, 100 - 13] == 9.25
    assert KittiDC(kitti_root, use_velodyne=False)["f1"].sampling is not None


def test_kitti_errors(kitti_root: Path, tmp_path: Path):
    (kitti_root / "f0" / "intrinsics.txt").unlink()
    with pytest.raises(MissingFileError, match="intrinsics.txt"):
        KittiDC(kitti_root)["f0"]
    with pytest.raises(MissingFileError, match="nope"):
        KittiDC(tmp_path / "nope")
    with pytest.raises(InputError, match="crop"):
        KittiDC(kitti_root, crop="top")
    with pytest.raises(InputError, match="no frame named"):
        KittiDC(kitti_root).load("zz")
    (kitti_root / "f1" / "intrinsics.txt").write_text("1 2 3\n")
    with pytest.raises(DataFileError, match="found 3 number"):
        KittiDC(kitti_root)["f1"]
    small = tmp_path / "small"
    small.mkdir()
    write_image(small / "image.png", textured(40, 60))
    write_depth(small / "groundtruth_depth.png", np.full((40, 60), 5.0, np.float32))
    (small / "intrinsics.txt").write_text("50 50 30 20")
    with pytest.raises(DataFileError, match="1216x352.*60x40"):
        KittiDC(small)[0]
    assert KittiDC(small, crop="none")[0].image.shape == (40, 60, 3)  # a frame folder as root
    empty = tmp_path / "empty"
    (empty / "x").mkdir(parents=True)
    with pytest.raises(DataFileError, match="no KITTI DC frame"):
        KittiDC(empty)


# --------------------------------------------------------------------------- NYU


def make_nyu_frame(root: Path, name: str, size: tuple[int, int] = (640, 480)) -> Path:
    d = root / name
    d.mkdir(parents=True)
    w, h = size
    image = np.zeros((h, w, 3), np.uint8)
    image[..., 0] = np.linspace(0, 255, w, dtype=np.uint8)[None, :]
    write_image(d / "rgb.jpg", image)
    depth = np.zeros((h, w), np.float32)
    depth[100:400, 100:500] = 2.0  # valid block
    depth[::2, ::4] = 0.0  # holes on a grid
    depth[12:14, 16:18] = 3.25  # a 2x2 block -> half-res (6, 8) -> crop (0, 0)
    write_depth(d / "depth.png", depth, format="mm")
    (d / "intrinsics.txt").write_text("518.858 0 325.582\n0 519.47 253.736\n0 0 1\n")
    return d


def test_nyu_paper_protocol(tmp_path: Path):
    make_nyu_frame(tmp_path / "nyu", "a")
    ds = NYUv2(tmp_path / "nyu")
    s = ds[0]
    assert s.image.shape == (228, 304, 3) and s.image.dtype == np.uint8
    assert s.gt_depth.shape == (228, 304) and s.gt_depth.dtype == np.float32
    assert s.gt_depth[0, 0] == pytest.approx(3.25)  # mm round trip through resize + crop
    assert set(np.unique(s.gt_depth)) <= {0.0, 2.0, np.float32(3.25)}  # nearest: nothing blended
    K = Intrinsics(518.858, 519.47, 325.582, 253.736).scaled(0.5).cropped(8, 6)
    assert s.intrinsics == K and s.intrinsics.fx == pytest.approx(259.429)
    assert s.sampling.count == 500 and s.sampling.method == "random" and s.baseline == 0.15
    assert np.array_equal(s.sparse_depth, ds[0].sparse_depth)
    assert NYUv2(tmp_path / "nyu", count=100, seed=2)[0].sampling == HintSampling(
        "random", 100, pytest.approx(100 / (s.gt_depth > 0).sum()), 2
    )
    full = NYUv2(tmp_path / "nyu", protocol="full")[0]
    assert full.image.shape == (480, 640, 3) and full.intrinsics.cx == pytest.approx(325.582)


def test_nyu_errors(tmp_path: Path):
    make_nyu_frame(tmp_path / "n", "odd", size=(320, 240))
    with pytest.raises(DataFileError, match="640x480 frame, found 320x240"):
        NYUv2(tmp_path / "n")[0]
    assert NYUv2(tmp_path / "n", protocol="full")[0].image.shape == (240, 320, 3)
    (tmp_path / "n" / "odd" / "intrinsics.txt").unlink()
    with pytest.raises(MissingFileError, match="intrinsics.txt"):
        NYUv2(tmp_path / "n", protocol="full")[0]
    k = Intrinsics(200, 200, 160, 120)
    assert NYUv2(tmp_path / "n", protocol="full", intrinsics=k)[0].intrinsics == k


# --------------------------------------------------------------------------- VOID


def make_void_group(group: Path, names: list[str], *, k: bool = True, validity: bool = False) -> None:
    for i, name in enumerate(names):
        write_image(group / "image" / f"{name}.png", textured(40, 60, i))
        sparse = np.zeros((40, 60), np.float32)
        sparse[5, 7] = 1.5
        sparse[30, 50] = 2.75
        write_depth(group / "sparse_depth" / f"{name}.png", sparse)
        write_depth(group / "ground_truth" / f"{name}.png", np.full((40, 60), 3.0, np.float32))
        if validity:
            v = np.zeros((40, 60), np.uint8)
            v[5, 7] = 255
            write_grey8(group / "validity_map" / f"{name}.png", v)
    if k:
        (group / "K.txt").write_text("514.638 0 315.267\n0 518.858 247.358\n0 0 1\n")


def test_void_variants_units_and_intrinsics(tmp_path: Path):
    root = tmp_path / "void"
    make_void_group(root / "void_150", ["a", "b"])
    make_void_group(root / "void_500", ["c"])
    with pytest.raises(DataFileError, match="variant="):
        VOID(root)
    ds = VOID(root, variant=150)
    assert ds.names() == ["a", "b"]
    s = ds["a"]
    assert s.image.shape == (40, 60, 3) and s.sparse_depth.dtype == np.float32
    assert s.sparse_depth[5, 7] == 1.5 and s.sparse_depth[30, 50] == 2.75 and (s.sparse_depth > 0).sum() == 2
    assert np.all(s.gt_depth == 3.0) and s.sampling is None and s.baseline == 0.10
    assert s.intrinsics == Intrinsics(514.638, 518.858, 315.267, 247.358)
    assert VOID(root / "void_500").names() == ["c"]
    with pytest.raises(MissingFileError, match="void_1500"):
        VOID(root, variant=1500)
    with pytest.raises(InputError, match="variant"):
        VOID(root, variant=42)


def test_void_release_layout_validity_and_per_frame_k(tmp_path: Path):
    vroot = tmp_path / "void_1500"
    make_void_group(vroot / "data" / "seq1", ["x"], validity=True)
    make_void_group(vroot / "data" / "seq2", ["y"], k=False)
    (vroot / "data" / "seq2" / "intrinsics").mkdir()
    (vroot / "data" / "seq2" / "intrinsics" / "y.txt").write_text("100 0 30 0 100 20 0 0 1")
    ds = VOID(vroot)
    assert ds.names() == ["seq1/x", "seq2/y"]
    x = ds["seq1/x"]
    assert (x.sparse_depth > 0).sum() == 1 and x.sparse_depth[5, 7] == 1.5  # validity map applied
    assert ds["seq2/y"].intrinsics == Intrinsics(100, 100, 30, 20)
    (vroot / "data" / "seq2" / "intrinsics" / "y.txt").unlink()
    (vroot / "data" / "seq2" / "intrinsics").rmdir()
    with pytest.raises(MissingFileError, match="K.txt"):
        VOID(vroot)["seq2/y"]
    (vroot / "data" / "seq1" / "ground_truth" / "x.png").unlink()
    with pytest.raises(MissingFileError, match="x.png"):
        VOID(vroot)["seq1/x"]


# --------------------------------------------------------------------------- Middlebury


def make_mb2001(scene: Path, *, info: str | None = "4\n59\n", palette: bool = True) -> None:
    scene.mkdir(parents=True)
    write_image(scene / "imL.png", textured(40, 60, 1))
    write_image(scene / "imR.png", textured(40, 60, 2))
    values = np.zeros((40, 60), np.uint8)
    values[:, :] = 80  # 80 / 4 = 20 px
    values[10:20, 10:20] = 120  # 30 px
    values[0, 0] = 0  # unknown
    if palette:  # grey palette whose indices are not the grey values
        grey = [0, 80, 120]
        index = np.searchsorted(grey, values).astype(np.uint8)
        write_palette_png(scene / "groundtruth.png", index, [(g, g, g) for g in grey])
    else:
        write_grey8(scene / "groundtruth.png", values)
    allm = np.full((40, 60), 255, np.uint8)
    allm[:, :2] = 0  # border strip
    write_grey8(scene / "all.png", allm)
    write_grey8(scene / "nonocc.png", np.where(values == 120, 0, 255))
    disc = np.full((40, 60), 128, np.uint8)
    disc[10:20, 10:20] = 255
    write_grey8(scene / "disc.png", disc)
    if info is not None:
        (scene / "info.txt").write_text(info)


def test_middlebury_2001_palette_scale_masks_nominal_rig(tmp_path: Path):
    make_mb2001(tmp_path / "mb" / "2003_teddy")
    s = Middlebury(tmp_path / "mb")["2003_teddy"]
    assert s.gt_disparity[5, 5] == 20.0 and s.gt_disparity[15, 15] == 30.0  # grey value / 4
    assert s.gt_disparity[0, 0] == 0 and s.gt_disparity[5, 1] == 0  # unknown, outside all.png
    assert s.gt_depth[5, 5] == pytest.approx(60 * 0.1 / 20)  # nominal f = width, B = 0.1 m
    assert not s.metric and "nominal rig" in s.rig_note and "disparity" in s.rig_note
    assert s.intrinsics == Intrinsics.from_focal(60, 60, 40) and s.baseline == 0.1
    assert set(s.masks) == {"nonocc", "all", "disc"} and s.masks["disc"].sum() == 100
    assert not s.masks["nonocc"][15, 15] and s.right_image.shape == (40, 60, 3)
    assert s.sampling.method == "random" and s.sampling.density == pytest.approx(0.05, abs=1e-3)
    hit = s.sparse_depth > 0
    assert np.array_equal(s.sparse_depth[hit], s.gt_depth[hit])
    none = Middlebury(tmp_path / "mb", gt_mask="none")[0]
    assert none.gt_disparity[5, 1] == 20.0
    nonocc = Middlebury(tmp_path / "mb", gt_mask="nonocc")[0]
    assert nonocc.gt_disparity[15, 15] == 0


def test_middlebury_scale_table_and_colour_palette(tmp_path: Path):
    make_mb2001(tmp_path / "tsukuba", info=None, palette=False)
    s = Middlebury(tmp_path / "tsukuba")[0]  # scene folder as root, table scale 16
    assert s.info["disparity_scale"] == 16 and s.gt_disparity[5, 5] == 5.0
    make_mb2001(tmp_path / "unknown_scene", info=None)
    with pytest.raises(DataFileError, match="disparity_scale="):
        Middlebury(tmp_path / "unknown_scene")[0]
    assert Middlebury(tmp_path / "unknown_scene", disparity_scale=8)[0].gt_disparity[5, 5] == 10.0
    colour = tmp_path / "colour"
    make_mb2001(colour)
    write_palette_png(colour / "groundtruth.png", np.zeros((40, 60), np.uint8), [(255, 0, 0)])
    with pytest.raises(DataFileError, match="colour"):
        Middlebury(colour)[0]


def test_middlebury_2005_half_and_2014_metric(tmp_path: Path):
    half = tmp_path / "mb" / "2005_art_half"
    write_image(half / "view1.png", textured(40, 60))
    write_image(half / "view5.png", textured(40, 60, 3))
    disp = np.full((40, 60), 100, np.uint8)
    disp[0, :] = 0
    write_grey8(half / "disp1.png", disp)
    s = Middlebury(half)[0]
    assert s.gt_disparity[5, 5] == 50.0 and s.gt_disparity[0, 3] == 0 and not s.metric
    assert s.gt_depth[5, 5] == pytest.approx(60 * 0.1 / 50)

    m14 = tmp_path / "mb" / "2014_motorcycle"
    write_image(m14 / "im0.png", textured(40, 60))
    write_image(m14 / "im1.png", textured(40, 60, 4))
    d = np.full((40, 60), 50.0, np.float32)
    d[3, 4] = np.inf
    write_pfm(m14 / "disp0.pfm", d)
    (m14 / "calib.txt").write_text(
        "cam0=[100 0 30; 0 100 20; 0 0 1]\ncam1=[100 0 35; 0 100 20; 0 0 1]\n"
        "doffs=5\nbaseline=200.0\nwidth=60\nheight=40\nndisp=64\n"
    )
    t = Middlebury(m14)[0]
    assert t.metric and "calibrated" in t.rig_note and t.baseline == pytest.approx(0.2)
    assert t.gt_depth[5, 5] == pytest.approx(100 * 0.2 / (50 + 5)) and t.gt_depth[3, 4] == 0
    assert t.intrinsics == Intrinsics(100, 100, 30, 20) and t.gt_disparity[3, 4] == 0
    assert Middlebury(tmp_path / "mb").names() == ["2005_art_half", "2014_motorcycle"]
    (m14 / "calib.txt").unlink()
    with pytest.raises(MissingFileError, match="calib.txt"):
        Middlebury(m14)[0]


# --------------------------------------------------------------------------- DDAD


T_CAM_FROM_LIDAR = np.array([[0, -1, 0, 0.0], [0, 0, -1, 0.2], [1, 0, 0, 0.0], [0, 0, 0, 1]])


def make_ddad_frame(root: Path, name: str, *, accumulated: bool = False) -> Path:
    d = root / name
    d.mkdir(parents=True)
    write_image(d / "rgb_CAMERA_01.jpg", textured(40, 60))
    (d / "K_CAMERA_01.txt").write_text("50 0 29.5\n0 50 19.5\n0 0 1\n")
    np.savetxt(d / "T_cam_from_lidar.txt", T_CAM_FROM_LIDAR)
    # A wall 10 m ahead (LiDAR x forward, y left, z up), sampled on a grid; some points behind.
    y, z = np.meshgrid(np.linspace(-5, 5, 40), np.linspace(-3.5, 4, 30))
    pts = np.stack([np.full(y.size, 10.0), y.ravel(), z.ravel(), np.ones(y.size)], axis=1)
    pts = np.concatenate([pts, [[-5.0, 0, 0, 1]]])
    np.savez(d / "lidar_points.npz", data=pts)
    if accumulated:
        acc = np.zeros((40, 60), np.float32)
        acc[::2, ::2] = 10.0
        write_depth(d / "accumulated_3sweeps_depth.png", acc)
    return d


def test_ddad_holdout_split(tmp_path: Path):
    make_ddad_frame(tmp_path / "ddad", "f0")
    make_ddad_frame(tmp_path / "ddad", "f1", accumulated=True)
    ds = DDAD(tmp_path / "ddad", hint_fraction=0.2, seed=5)
    s = ds["f0"]
    assert s.image.shape == (40, 60, 3) and s.baseline == 0.30
    hints, gt = s.sparse_depth > 0, s.gt_depth > 0
    assert not (hints & gt).any()  # disjoint
    n = s.info["projected_pixels"]
    assert hints.sum() + gt.sum() == n and n > 100
    assert s.sampling == HintSampling("holdout", int(hints.sum()), pytest.approx(hints.sum() / n), 5)
    assert s.sampling.density == pytest.approx(0.2, abs=0.01)
    assert np.allclose(s.gt_depth[gt], 10.0) and np.allclose(s.sparse_depth[hints], 10.0)
    assert np.array_equal(DDAD(tmp_path / "ddad", hint_fraction=0.2, seed=5)["f0"].sparse_depth, s.sparse_depth)
    filt = DDAD(tmp_path / "ddad", filter_occlusions=True)["f0"]
    assert filt.info["occlusion_filter"] == (7, 1.0)


def test_ddad_holdout_by_count_or_density_as_eval_sets_them(tmp_path: Path):
    make_ddad_frame(tmp_path / "ddad", "f0")
    s = DDAD(tmp_path / "ddad", count=50, seed=1)["f0"]
    hints, gt = s.sparse_depth > 0, s.gt_depth > 0
    assert hints.sum() == 50 and not (hints & gt).any()
    assert hints.sum() + gt.sum() == s.info["projected_pixels"]
    assert s.sampling.count == 50
    by_density = DDAD(tmp_path / "ddad", density=0.2, seed=5)["f0"]
    assert np.array_equal(by_density.sparse_depth, DDAD(tmp_path / "ddad", hint_fraction=0.2, seed=5)["f0"].sparse_depth)
    n = s.info["projected_pixels"]
    with pytest.raises(DataFileError, match=f"count={n} hints, but only {n} LiDAR pixels"):
        DDAD(tmp_path / "ddad", count=n)["f0"]
    for bad, match in (({"count": 0}, "count: an integer"), ({"count": 2.5}, "count: an integer"),
                       ({"density": 1.0}, "density: must lie"), ({"density": 0.1, "count": 5}, "not both"),
                       ({"gt": "accumulated", "count": 5}, "uses every LiDAR pixel")):
        with pytest.raises(InputError, match=match):
            DDAD(tmp_path / "ddad", **bad)


def test_ddad_accumulated_and_errors(tmp_path: Path):
    make_ddad_frame(tmp_path / "ddad", "f0")
    make_ddad_frame(tmp_path / "ddad", "f1", accumulated=True)
    acc = DDAD(tmp_path / "ddad", gt="accumulated")
    assert acc.names() == ["f1"]
    s = acc[0]
    assert s.sampling is None and s.gt_depth[0, 0] == 10.0 and (s.gt_depth > 0).sum() == 20 * 30
    ex = DDAD(tmp_path / "ddad", gt="accumulated", exclude_hints_from_gt=True)[0]
    assert not ((ex.gt_depth > 0) & (ex.sparse_depth > 0)).any()
    (tmp_path / "ddad" / "f1" / "accumulated_3sweeps_depth.png").unlink()
    with pytest.raises(DataFileError, match="accumulated_3sweeps_depth.png"):
        DDAD(tmp_path / "ddad", gt="accumulated")
    (tmp_path / "ddad" / "f0" / "T_cam_from_lidar.txt").unlink()
    with pytest.raises(MissingFileError, match="T_cam_from_lidar.txt"):
        DDAD(tmp_path / "ddad")["f0"]
    np.savez(tmp_path / "ddad" / "f1" / "lidar_points.npz", points=np.zeros((3, 4)))
    with pytest.raises(DataFileError, match="no array 'data'.*points"):
        DDAD(tmp_path / "ddad")["f1"]
    with pytest.raises(InputError, match="hint_fraction"):
        DDAD(tmp_path / "ddad", hint_fraction=1.0)


# --------------------------------------------------------------------------- folder


def make_user_folder(root: Path) -> Path:
    write_image(root / "image" / "a.png", textured(40, 60))
    write_image(root / "image" / "b.jpg", textured(40, 60, 1))
    sa = np.zeros((40, 60), np.float32)
    sa[4, 5] = 1.234567
    (root / "sparse").mkdir(parents=True)
    np.save(root / "sparse" / "a.npy", sa)
    sb = np.zeros((40, 60), np.float32)
    sb[6, 7] = 2.5
    write_depth(root / "sparse" / "b.png", sb)
    write_depth(root / "gt" / "a.pfm", np.full((40, 60), 4.0, np.float32))
    write_depth(root / "gt" / "b.npz", np.full((40, 60), 5.0, np.float32))
    (root / "intrinsics.txt").write_text("60, 61, 29.5, 19.5\n")
    return root


def test_folder_layout_units(tmp_path: Path):
    root = make_user_folder(tmp_path / "mine")
    ds = FolderDataset(root)
    assert ds.names() == ["a", "b"] and len(ds) == 2
    a, b = list(ds)
    assert a.sparse_depth[4, 5] == np.float32(1.234567) and a.sampling is None and np.all(a.gt_depth == 4.0)
    assert b.sparse_depth[6, 7] == 2.5 and np.all(b.gt_depth == 5.0)  # PNG = KITTI / 256
    assert a.intrinsics == Intrinsics(60, 61, 29.5, 19.5) and a.baseline == 0.1
    (root / "intrinsics").mkdir()
    (root / "intrinsics" / "a.txt").write_text("10 0 1 0 10 2 0 0 1")
    assert FolderDataset(root)["a"].intrinsics == Intrinsics(10, 10, 1, 2)
    with pytest.raises(MissingFileError, match="b.txt"):
        FolderDataset(root)["b"]


def test_folder_gt_only_mm_and_errors(tmp_path: Path):
    root = tmp_path / "g"
    write_image(root / "image" / "x.png", textured(40, 60))
    write_depth(root / "gt" / "x.png", np.full((40, 60), 3.0, np.float32), format="mm")
    (root / "intrinsics.txt").write_text("50 0 30 0 50 20 0 0 1")
    s = FolderDataset(root, png_format="mm", count=10, seed=1)[0]
    assert np.all(s.gt_depth == 3.0) and s.sampling == HintSampling("random", 10, 10 / 2400, 1)
    assert FolderDataset(root)[0].gt_depth[0, 0] == pytest.approx(3000 / 256)  # default /256
    (root / "sparse").mkdir()
    with pytest.raises(MissingFileError, match="sparse"):
        FolderDataset(root)[0]
    (root / "sparse").rmdir()
    (root / "gt" / "x.png").rename(root / "x.png")
    (root / "gt").rmdir()
    with pytest.raises(MissingFileError, match="neither sparse/ nor gt/"):
        FolderDataset(root)


# --------------------------------------------------------------------------- open_dataset


def test_open_dataset_detects_every_kind(tmp_path: Path, kitti_root: Path):
    make_nyu_frame(tmp_path / "nyu", "a")
    make_void_group(tmp_path / "void_500", ["a"])
    make_mb2001(tmp_path / "mb" / "2003_teddy")
    make_ddad_frame(tmp_path / "ddad", "f0")
    make_user_folder(tmp_path / "mine")
    roots = {
        "kitti_dc": kitti_root,
        "nyu": tmp_path / "nyu",
        "void": tmp_path / "void_500",
        "middlebury": tmp_path / "mb",
        "ddad": tmp_path / "ddad",
        "folder": tmp_path / "mine",
    }
    assert set(roots) == set(DATASET_KINDS)
    for kind, root in roots.items():
        assert detect_kind(root) == kind
        ds = open_dataset(root)
        assert len(ds) >= 1 and ds.kind == kind
        assert open_dataset(root, kind=kind).names() == ds.names()
    assert detect_kind(kitti_root / "f0") == "kitti_dc"
    assert open_dataset(kitti_root, crop="paper")[0].image.shape == (240, 1216, 3)
    with pytest.raises(InputError, match="unknown option"):
        open_dataset(kitti_root, cropp="paper")
    with pytest.raises(InputError, match="kind"):
        open_dataset(kitti_root, kind="kitti")
    with pytest.raises(MissingFileError, match="missing"):
        open_dataset(tmp_path / "missing")
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "readme.txt").write_text("hi")
    with pytest.raises(DataFileError, match="readme.txt"):
        open_dataset(junk)
    mixed = tmp_path / "mixed"
    make_nyu_frame(mixed, "nyu_frame")
    make_ddad_frame(mixed, "ddad_frame")
    with pytest.raises(DataFileError, match="several dataset kinds"):
        detect_kind(mixed)


def test_read_intrinsics_file_formats(tmp_path: Path):
    p = tmp_path / "k.txt"
    p.write_text("[[50, 0, 30], [0, 51, 20], [0, 0, 1]]")
    assert read_intrinsics_file(p) == Intrinsics(50, 51, 30, 20)
    p.write_text("50 0 30 0 51 20 0 0 2")
    with pytest.raises(DataFileError, match="K\\[2,2\\]"):
        read_intrinsics_file(p)
    p.write_text(json.dumps({"camera": {"f_x": 1.0, "f_y": 2.0, "c_x": 3.0, "c_y": 4.0}}))
    assert read_intrinsics_file(p) == Intrinsics(1, 2, 3, 4)
    p.write_text("fx 50")
    with pytest.raises(DataFileError, match="'fx'"):
        read_intrinsics_file(p)


# --------------------------------------------------------------------------- scan-line sampling


def test_scanline_hints_straight_lines_and_record():
    gt = np.full((100, 80), 5.0, np.float32)
    gt[:10] = 0
    sparse, rec = sample_scanline_hints(gt, lines=10, jitter=0.0, seed=0)
    rows = np.flatnonzero((sparse > 0).any(axis=1))
    assert rows.size == 10 and rows[0] == 10 and rows[-1] == 99
    assert np.all((sparse[rows] > 0).sum(axis=1) == 80)
    assert rec == HintSampling("scanlines", 800, 800 / gt[gt > 0].size, 0)
    again, rec2 = sample_scanline_hints(gt, lines=10, jitter=0.0, seed=0)
    assert np.array_equal(sparse, again) and rec == rec2


def test_scanline_hints_jitter_dropout_columns_and_curvature():
    gt = np.random.default_rng(0).uniform(1, 10, (120, 160)).astype(np.float32)
    a, ra = sample_scanline_hints(gt, lines=32, seed=7)
    b, _ = sample_scanline_hints(gt, lines=32, seed=7)
    c, _ = sample_scanline_hints(gt, lines=32, seed=8, jitter=2.0)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    hit = a > 0
    assert np.array_equal(a[hit], gt[hit]) and ra.method == "scanlines" and ra.count == hit.sum()
    d, rd = sample_scanline_hints(gt, lines=32, seed=7, line_dropout=0.5)
    assert rd.count < ra.count
    e, re_ = sample_scanline_hints(gt, lines=32, seed=7, column_step=4)
    assert re_.count == pytest.approx(ra.count / 4, rel=0.1)
    K = Intrinsics(80, 80, 79.5, 59.5)
    f, _ = sample_scanline_hints(gt, lines=8, seed=1, jitter=0.0, intrinsics=K)
    top_line = np.argwhere(f > 0)
    r0 = top_line[top_line[:, 0] == top_line[:, 0].min()]
    assert r0[:, 1].min() > 0  # the top line bends upward at the image edges: not a full row
    for kwargs in ({"lines": 0}, {"column_step": 0}, {"line_dropout": 1.0}, {"jitter": -1}):
        with pytest.raises(InputError):
            sample_scanline_hints(gt, **kwargs)
    with pytest.raises(InputError, match="no valid"):
        sample_scanline_hints(np.zeros((5, 5), np.float32))


# --------------------------------------------------------------------------- real data


@needs_data("kitti_dc")
def test_real_kitti_dc():
    ds = open_dataset(SHARED_DATA / "kitti_dc")
    assert isinstance(ds, KittiDC) and len(ds) == 2
    for s in ds:
        assert s.image.shape == (352, 1216, 3) and s.gt_depth.shape == (352, 1216)
        v = s.gt_depth[s.gt_depth > 0]
        assert 0.15 < v.size / s.gt_depth.size < 0.3 and v.min() >= 5 and v.max() <= 85
        assert s.intrinsics.cx == pytest.approx(604.0814 - 13, abs=1e-3)
        assert s.intrinsics.cy == pytest.approx(180.5066 - 23, abs=1e-3)
        assert s.sampling is not None  # no velodyne_raw here: hints come from the GT
    assert KittiDC(SHARED_DATA / "kitti_dc", crop="paper")[0].image.shape == (240, 1216, 3)


@needs_data("nyu_v2")
def test_real_nyu():
    ds = open_dataset(SHARED_DATA / "nyu_v2")
    assert isinstance(ds, NYUv2) and len(ds) == 2
    for s in ds:
        assert s.image.shape == (228, 304, 3) and (s.sparse_depth > 0).sum() == 500
        v = s.gt_depth[s.gt_depth > 0]
        assert 0.6 < v.size / s.gt_depth.size < 0.9
        assert v.min() >= 0.7 and v.max() <= 8.3
        assert s.intrinsics.fx == pytest.approx(518.858 / 2, abs=1e-3)


@needs_data("middlebury")
def test_real_middlebury():
    ds = open_dataset(SHARED_DATA / "middlebury")
    assert isinstance(ds, Middlebury)
    assert ds.names() == ["2001_tsukuba", "2001_venus", "2003_teddy", "2005_reindeer_half"]
    max_disp = {"2001_tsukuba": 15, "2001_venus": 19, "2003_teddy": 59, "2005_reindeer_half": 128}
    shapes = {"2001_tsukuba": (288, 384), "2001_venus": (383, 434), "2003_teddy": (375, 450),
              "2005_reindeer_half": (555, 671)}
    for s in ds:
        assert s.image.shape[:2] == s.gt_disparity.shape == shapes[s.name]
        d = s.gt_disparity[s.gt_disparity > 0]
        # info.txt's second line bounds the search range; venus' GT reaches 19.125 px (> 19)
        assert d.size / s.gt_disparity.size > 0.75 and d.max() <= max_disp[s.name] + 1
        assert not s.metric and "nominal" in s.rig_note and s.right_image is not None
    tsukuba = ds["2001_tsukuba"]
    assert set(np.unique(tsukuba.gt_disparity)) <= {0.0, 5.0, 6.0, 7.0, 8.0, 10.0, 11.0, 14.0}


@needs_data("ddad_like")
def test_real_ddad():
    ds = open_dataset(SHARED_DATA / "ddad_like")
    assert isinstance(ds, DDAD) and ds.names() == ["scene_01_frame0", "scene_01_frame1", "scene_01_frame2"]
    s = ds[0]
    assert s.image.shape == (1216, 1936, 3)
    ref = read_depth(SHARED_DATA / "ddad_like" / "scene_01_frame0" / "projected_lidar_depth.png")
    union = np.maximum(s.sparse_depth, s.gt_depth)
    assert np.array_equal(union > 0, ref > 0)
    assert np.abs(union - ref).max() <= 1 / 256
    assert s.sampling.method == "holdout" and 200 < s.sampling.count < 300  # 5 % of ~4.8 k pixels
    acc = DDAD(SHARED_DATA / "ddad_like", gt="accumulated")
    assert acc.names() == ["scene_01_frame1"]
    a = acc[0]
    assert 12_000 < (a.gt_depth > 0).sum() < 14_000 and 4_000 < (a.sparse_depth > 0).sum() < 5_500


@needs_data("void", "calibration_only")
def test_real_void_calibration_reads_as_intrinsics():
    k = read_intrinsics_file(SHARED_DATA / "void" / "calibration_only" / "calibration.json")
    assert k == Intrinsics(514.638, 518.858, 315.267, 247.358)


def test_frame_without_ground_truth_to_sample_from_names_it(tmp_path: Path):
    root = tmp_path / "z"
    write_image(root / "image" / "x.png", textured(40, 60))
    write_depth(root / "gt" / "x.npy", np.zeros((40, 60), np.float32))
    (root / "intrinsics.txt").write_text("50 50 30 20")
    with pytest.raises(DataFileError, match="x.png: ground truth has no valid pixel"):
        FolderDataset(root)[0]
