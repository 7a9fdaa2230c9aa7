from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from vpp4dc.cli import main
from vpp4dc.io import read_depth, write_depth


@pytest.fixture
def frame(tmp_path, plane_scene):
    img = tmp_path / "frame.png"
    cv2.imwrite(str(img), cv2.cvtColor(plane_scene["image"], cv2.COLOR_RGB2BGR))
    sparse = np.zeros_like(plane_scene["depth"])
    g = np.random.default_rng(0)
    idx = g.choice(sparse.size, 800, replace=False)
    sparse.flat[idx] = plane_scene["depth"].flat[idx]
    sp = tmp_path / "sparse.png"
    write_depth(sp, sparse, format="kitti")
    return {"image": img, "sparse": sp, "depth": plane_scene["depth"], "dir": tmp_path}


def test_plugins_lists_the_opencv_matchers(capsys):
    assert main(["plugins"]) == 0
    report = json.loads(capsys.readouterr().out)
    by_name = {m["name"]: m for m in report["matchers"]}
    assert by_name["sgm"]["distribution"] == "vpp4dc"  # the core's own plugin (no longer vpp4dc-opencv)
    assert by_name["bm"]["distribution"] == "vpp4dc"
    assert {"random", "rgb", "adaptive"} <= {p["name"] for p in report["patterns"]}
    assert report["broken"] == []


def test_complete_writes_depth_and_preview(frame, capsys):
    out = frame["dir"] / "out"
    args = ["complete", "--image", str(frame["image"]), "--sparse", str(frame["sparse"]),
            "--intrinsics", "200,200,80,48", "--baseline", "0.2", "--matcher", "sgm",
            "--matcher-options", '{"num_disparities": 64}', "--pattern", "adaptive", "-o", str(out)]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    depth = read_depth(out / "frame_depth.png")
    npy = np.load(out / "frame_depth.npy")
    assert depth.shape == (96, 160) and npy.shape == (96, 160)
    assert np.median(np.abs(npy - frame["depth"]) / frame["depth"]) < 0.03
    assert (out / "frame_depth_color.png").stat().st_size > 0
    assert summary["hints"] == 800
    # a second run refuses to overwrite, then --overwrite replaces
    assert main(args) == 1
    assert "exists" in capsys.readouterr().err
    assert main(args + ["--overwrite"]) == 0


def test_complete_from_points_with_a_focal(frame, tmp_path, capsys):
    g = np.random.default_rng(1)
    pts = np.c_[g.uniform(-1, 1, 2000), g.uniform(-0.5, 0.5, 2000), g.uniform(3, 4, 2000)]
    np.savez(tmp_path / "pts.npz", data=pts)
    out = tmp_path / "o2"
    assert main(["complete", "--image", str(frame["image"]), "--points", str(tmp_path / "pts.npz"),
                 "--focal", "100", "--baseline", "0.2", "--matcher-options", '{"num_disparities": 16}',
                 "--filter-occluded", "-o", str(out)]) == 0
    assert (out / "frame_depth.npy").exists()


def test_complete_never_overwrites_an_input(frame, capsys):
    # -o pointing at the input folder with the input named like an output
    target = frame["dir"] / "frame_depth.png"
    frame["sparse"].rename(target)
    before = target.read_bytes()
    code = main(["complete", "--image", str(frame["image"]), "--sparse", str(target), "--focal", "200",
                 "--baseline", "0.2", "-o", str(frame["dir"]), "--overwrite"])
    assert code == 1
    assert "overwrite an input" in capsys.readouterr().err
    assert target.read_bytes() == before


@pytest.mark.parametrize(
    "extra,message",
    [
        (["--matcher", "nope"], "no matcher named 'nope'"),
        (["--pattern", "zigzag"], "no pattern named 'zigzag'"),
        (["--matcher-options", "{bad json"], "not valid JSON"),
        (["--matcher-options", '{"num_disparities": 10}'], "num_disparities"),
        (["--baseline", "-1"], "baseline"),
    ],
)
def test_complete_errors_are_clear(frame, capsys, extra, message):
    args = ["complete", "--image", str(frame["image"]), "--sparse", str(frame["sparse"]), "--focal", "200",
            "--baseline", "0.2", "-o", str(frame["dir"] / "x")] + extra
    assert main(args) == 1
    assert message in capsys.readouterr().err


def test_missing_file_is_named(tmp_path, capsys):
    code = main(["complete", "--image", str(tmp_path / "missing.png"), "--sparse", "x.png", "--focal", "1",
                 "--baseline", "1", "-o", str(tmp_path)])
    assert code == 1
    assert "missing.png" in capsys.readouterr().err


def test_demo_prints_vpp_and_interpolation_metrics(capsys, tmp_path):
    """An explicit --matcher: that method's row and the interpolations (the default method's
    rows: tests/test_default_method.py)."""
    pytest.importorskip("skimage", reason="the demo sample ships with scikit-image (vpp4dc[demo])")
    assert main(["demo", "--json", "--hints", "3000", "--matcher", "sgm", "-o", str(tmp_path / "demo")]) == 0
    out = capsys.readouterr().out
    report = json.loads(out[: out.rindex("}") + 1])
    rows = report["metrics"]
    assert set(rows) == {"VPP + sgm (random)", "nearest interpolation", "linear interpolation"}
    for row in rows.values():
        for split in ("all", "non_hint"):
            assert 0 < row[split]["mae"] < 1.0 and row[split]["rmse"] >= row[split]["mae"]
        assert 0 < row["non_hint_disparity_px"]["epe"] < 10
    assert report["hints"]["count"] == 3000 and report["hints"]["method"] == "random"
    assert (tmp_path / "demo" / "demo_panel.png").exists()


def test_test_matcher_command_prints_the_check_table(capsys):
    assert main(["test-matcher", "sgm", "--options", '{"num_disparities": 32}']) == 0
    out = capsys.readouterr().out
    for check in ("output_contract", "inputs_not_modified", "constant_shift", "virtual_pattern_plane"):
        assert check in out
    assert main(["test-matcher", "nope"]) == 1
