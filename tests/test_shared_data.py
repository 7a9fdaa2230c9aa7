"""Checks against real frames in ../shared/data (skipped with a reason where it is absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vpp4dc.geometry.camera import Extrinsics, Intrinsics
from vpp4dc.geometry.conversions import project_points
from vpp4dc.io import read_depth

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
DDAD = SHARED / "data" / "ddad_like"


def needs_shared(*parts: str) -> pytest.MarkDecorator:
    """Skip, naming the missing folder, unless ``../shared/<parts>`` exists (it does in CI)."""
    path = SHARED.joinpath(*parts)
    return pytest.mark.skipif(not path.exists(), reason=f"needs ../shared/{'/'.join(parts)} (not present here)")


@needs_shared("data", "ddad_like")
@pytest.mark.parametrize("frame", ["scene_01_frame0", "scene_01_frame1", "scene_01_frame2"])
def test_lidar_projection_reproduces_the_datasets_projected_depth(frame):
    d = DDAD / frame
    ref = read_depth(d / "projected_lidar_depth.png", format="kitti")
    K = Intrinsics.from_matrix(np.loadtxt(d / "K_CAMERA_01.txt"))
    T = Extrinsics.from_matrix(np.loadtxt(d / "T_cam_from_lidar.txt"))
    with np.load(d / "lidar_points.npz") as data:
        points = data["data"]
    mine = project_points(points, K, ref.shape, T)
    assert np.array_equal(mine > 0, ref > 0)  # the same pixels, nearest point per pixel
    assert np.abs(mine[ref > 0] - ref[ref > 0]).max() <= 1 / 256  # KITTI PNG quantisation
