"""`vpp4dc complete --matcher raft-stereo|igev-stereo|psmnet --weights FILE` end to end on a real KITTI frame."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")

from vpp4dc.cli import main  # noqa: E402
from vpp4dc.io import read_depth  # noqa: E402

SHARED = Path(__file__).resolve().parents[3].parent / "shared"
FRAME = SHARED / "data" / "kitti_dc" / "metric3d_kitti_demo_0000000005"
RAFT = SHARED / "reference" / "raftstereo-default.random.pth"
PSM = SHARED / "reference" / "psmnet" / "psmnet-kitti2015.tar"


def _sparse(tmp_path: Path) -> Path:
    from vpp4dc.io import write_depth

    gt = read_depth(FRAME / "groundtruth_depth.png")
    g = np.random.default_rng(0)
    ys, xs = np.nonzero(gt > 0)
    keep = g.choice(ys.size, 3000, replace=False)
    sparse = np.zeros_like(gt)
    sparse[ys[keep], xs[keep]] = gt[ys[keep], xs[keep]]
    return write_depth(tmp_path / "sparse.png", sparse, format="kitti")


@pytest.mark.skipif(not (FRAME.exists() and RAFT.exists()), reason=f"needs {FRAME} and {RAFT} (not present here)")
def test_complete_with_raft_stereo_random_weights(tmp_path, capsys):
    sparse = _sparse(tmp_path)
    code = main(["complete", "--image", str(FRAME / "image.png"), "--sparse", str(sparse),
                 "--intrinsics", str(FRAME / "intrinsics.txt"), "--baseline", "0.54",
                 "--matcher", "raft-stereo", "--weights", str(RAFT), "--matcher-options", '{"iters": 2}',
                 "-o", str(tmp_path / "out")])
    # random weights: the disparities are meaningless (99 % NaN/0, the rest outside the hints' plausible
    # depth range): issue 16 item 5 makes that an error naming the matcher, not a written depth map
    assert code == 1
    err = capsys.readouterr().err
    assert "matcher 'raft-stereo' (from distribution 'vpp4dc-torch') gave no usable disparity" in err
    assert "of the 3000 hints" in err and not (tmp_path / "out" / "image_depth.npy").exists()


@pytest.mark.skipif(not (FRAME.exists() and PSM.exists()), reason=f"needs {FRAME} and {PSM} (not present here)")
def test_complete_with_psmnet_real_weights(tmp_path, capsys):
    sparse = _sparse(tmp_path)
    code = main(["complete", "--image", str(FRAME / "image.png"), "--sparse", str(sparse),
                 "--intrinsics", str(FRAME / "intrinsics.txt"), "--baseline", "0.54",
                 "--matcher", "psmnet", "--weights", str(PSM), "-o", str(tmp_path / "out")])
    assert code == 0
    capsys.readouterr()
    depth = np.load(tmp_path / "out" / "image_depth.npy")
    gt = read_depth(FRAME / "groundtruth_depth.png")
    valid = gt > 0
    assert depth.shape == gt.shape
    # trained weights: the completion is in the right range (median error well under 10 %)
    assert np.median(np.abs(depth[valid] - gt[valid]) / gt[valid]) < 0.1


def test_missing_weights_is_a_clear_cli_error(tmp_path, capsys):
    img = tmp_path / "i.png"
    from vpp4dc.io import write_depth, write_image

    write_image(img, np.zeros((40, 60, 3), np.uint8))
    d = np.zeros((40, 60), np.float32)
    d[10, 10] = 5.0
    write_depth(tmp_path / "s.png", d)
    code = main(["complete", "--image", str(img), "--sparse", str(tmp_path / "s.png"), "--focal", "50",
                 "--baseline", "0.1", "--matcher", "psmnet", "-o", str(tmp_path / "o")])
    assert code == 1
    assert "weights" in capsys.readouterr().err


IGEV = SHARED / "reference" / "igev-stereo.random.pth"


@pytest.mark.skipif(not (FRAME.exists() and IGEV.exists()), reason=f"needs {FRAME} and {IGEV} (not present here)")
def test_complete_with_igev_stereo_random_weights(tmp_path, capsys):
    sparse = _sparse(tmp_path)
    code = main(["complete", "--image", str(FRAME / "image.png"), "--sparse", str(sparse),
                 "--intrinsics", str(FRAME / "intrinsics.txt"), "--baseline", "0.54",
                 "--matcher", "igev-stereo", "--weights", str(IGEV), "--matcher-options", '{"iters": 1}',
                 "-o", str(tmp_path / "out")])
    assert code == 0
    capsys.readouterr()
    depth = np.load(tmp_path / "out" / "image_depth.npy")
    assert depth.shape == (375, 1242) and np.isfinite(depth).all() and (depth >= 0).all()
