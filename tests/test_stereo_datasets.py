"""Stereo training-set readers (vpp4dc.training.stereo_datasets) on small files the tests write."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vpp4dc.training.stereo_datasets import (
    FolderStereo,
    KittiStereo,
    MiddleburyStereo,
    SceneFlowStereo,
    detect_stereo_kind,
    open_stereo_dataset,
)
from vpp4dc.errors import DataFileError, InputError, MissingFileError
from vpp4dc.io import write_depth, write_image, write_pfm

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
H, W = 12, 16


def _img(seed: int, h: int = H, w: int = W) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def _disp(seed: int, h: int = H, w: int = W) -> np.ndarray:
    d = np.random.default_rng(seed).uniform(1, 40, (h, w)).astype(np.float32)
    d[0, :3] = 0
    return d


def _sceneflow(root: Path) -> None:
    for split, seq, n in (("TRAIN", "A/0000", "0006"), ("TRAIN", "A/0000", "0007"), ("TEST", "B/0001", "0006")):
        base = root / "flyingthings3d"
        write_image(base / "frames_cleanpass" / split / seq / "left" / f"{n}.png", _img(int(n)))
        write_image(base / "frames_cleanpass" / split / seq / "right" / f"{n}.png", _img(int(n) + 100))
        d = _disp(int(n))
        d[0, 0] = np.inf  # SceneFlow has no such values, but any non-finite one must read as unknown
        (base / "disparity" / split / seq / "left").mkdir(parents=True, exist_ok=True)
        write_pfm(base / "disparity" / split / seq / "left" / f"{n}.pfm", d)


def test_sceneflow(tmp_path):
    _sceneflow(tmp_path)
    assert detect_stereo_kind(tmp_path) == "sceneflow"
    ds = SceneFlowStereo(tmp_path)
    assert len(ds) == 3
    train = SceneFlowStereo(tmp_path, split="TRAIN")
    assert train.names() == ["flyingthings3d/TRAIN/A/0000/0006", "flyingthings3d/TRAIN/A/0000/0007"]
    f = train[0]
    assert np.array_equal(f.left, _img(6)) and np.array_equal(f.right, _img(106))
    expect = _disp(6)
    expect[0, 0] = 0
    assert np.array_equal(f.disparity, expect) and f.disparity.dtype == np.float32
    assert not f.valid[0, 0] and f.valid[5, 5]
    with pytest.raises(InputError, match="render_pass"):
        SceneFlowStereo(tmp_path, render_pass="dirty")
    with pytest.raises(MissingFileError, match="frames_finalpass"):
        SceneFlowStereo(tmp_path, render_pass="finalpass")


def test_sceneflow_missing_right_image_is_named(tmp_path):
    _sceneflow(tmp_path)
    (tmp_path / "flyingthings3d/frames_cleanpass/TRAIN/A/0000/right/0007.png").unlink()
    ds = SceneFlowStereo(tmp_path, split="TRAIN")
    with pytest.raises(MissingFileError, match=r"right/0007.png.*right image"):
        ds[1]


@pytest.mark.parametrize("version", [2012, 2015])
def test_kitti(tmp_path, version):
    names = ("image_2", "image_3", "disp_occ_0") if version == 2015 else ("colored_0", "colored_1", "disp_occ")
    t = tmp_path / "training"
    for i in range(2):
        write_image(t / names[0] / f"00000{i}_10.png", _img(i))
        write_image(t / names[1] / f"00000{i}_10.png", _img(i + 10))
        write_image(t / names[0] / f"00000{i}_11.png", _img(i + 20))  # no GT for _11 frames
        write_depth(t / names[2] / f"00000{i}_10.png", np.round(_disp(i) * 256) / 256, format="kitti")
    assert detect_stereo_kind(tmp_path) == "kitti"
    ds = KittiStereo(tmp_path)
    assert ds.names() == ["000000_10", "000001_10"]
    f = ds["000001_10"]
    assert np.allclose(f.disparity, _disp(1), atol=1 / 512) and f.disparity[0, 0] == 0
    assert np.array_equal(f.right, _img(11))
    with pytest.raises(MissingFileError, match="disp_noc"):
        KittiStereo(tmp_path, occluded=False)


def test_folder_layout_and_errors(tmp_path):
    for i in range(2):
        write_image(tmp_path / "left" / f"f{i}.png", _img(i))
        write_image(tmp_path / "right" / f"f{i}.png", _img(i + 1))
    (tmp_path / "disparity").mkdir()
    np.save(tmp_path / "disparity" / "f0.npy", _disp(0))
    write_pfm(tmp_path / "disparity" / "f1.pfm", _disp(1))
    ds = open_stereo_dataset(tmp_path)
    assert isinstance(ds, FolderStereo) and len(ds) == 2
    assert np.array_equal(ds[0].disparity, _disp(0)) and np.array_equal(ds[1].disparity, _disp(1))
    # shape mismatch: named with both sizes
    write_image(tmp_path / "right" / "f1.png", _img(1, H, W + 2))
    with pytest.raises(DataFileError, match=r"right/f1.png: right image is 18x12 \(WxH\) but the left image"):
        ds[1]
    np.save(tmp_path / "disparity" / "f0.npy", _disp(0, H + 1, W))
    with pytest.raises(DataFileError, match="disparity is 16x13"):
        ds[0]
    # a missing disparity file is found when the folder is opened
    write_image(tmp_path / "left" / "f2.png", _img(2))
    write_image(tmp_path / "right" / "f2.png", _img(2))
    with pytest.raises(MissingFileError, match="no disparity for f2.png"):
        FolderStereo(tmp_path)


def test_unknown_layouts(tmp_path):
    with pytest.raises(MissingFileError):
        open_stereo_dataset(tmp_path / "absent")
    (tmp_path / "x").mkdir()
    with pytest.raises(DataFileError, match="not a known stereo layout"):
        open_stereo_dataset(tmp_path / "x")
    with pytest.raises(InputError, match="kind"):
        open_stereo_dataset(tmp_path / "x", kind="eth3d")


@pytest.mark.skipif(not (SHARED / "middlebury").is_dir(), reason=f"{SHARED / 'middlebury'} not present")
def test_middlebury_shared():
    ds = MiddleburyStereo(SHARED / "middlebury")
    assert "2001_tsukuba" in ds.names()
    f = ds["2001_tsukuba"]
    assert f.left.shape == f.right.shape and f.disparity.shape == f.left.shape[:2]
    assert 0 < f.disparity.max() <= 16 and f.valid.mean() > 0.5
    assert detect_stereo_kind(SHARED / "middlebury") == "middlebury"
