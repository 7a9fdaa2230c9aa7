"""KITTI Depth Completion frames stored one folder per frame.

Layout (a frame folder, or a folder of frame folders)::

    FRAME/image.png               RGB, usually 1242x375 (uncropped)
    FRAME/groundtruth_depth.png   uint16, metres = value / 256, 0 = none
    FRAME/velodyne_raw.png        optional, uint16 / 256: the real sparse LiDAR input
    FRAME/intrinsics.txt          3x3 K (or its 9 values on one line)

When ``velodyne_raw.png`` is present it is the sparse input (``sampling`` None). Otherwise the
hints are drawn from the ground truth with a seed (``hints="random"``: 20 % of the valid
ground-truth pixels by default, about 4-5 % of the pixels in the benchmark crop like a real
64-beam Velodyne; or ``hints="scanlines"``: 64 LiDAR-like scan lines) and recorded in
``sampling``.

Crops (``crop=``), the principal point shifted accordingly:

* ``"none"``: the frame as stored.
* ``"benchmark"`` (default): the DC benchmark's 1216x352: the bottom 352 rows, 1216 columns
  centred (``left = (W - 1216) // 2``, i.e. columns 13..1228 of a 1242-wide frame).
* ``"paper"``: the benchmark crop, then its bottom 240 rows (1216x240, as VPP4DC evaluates).
"""

from __future__ import annotations

from pathlib import Path

import attrs
import numpy as np

from vpp4dc.datasets.base import (
    FrameDataset,
    check_choice,
    check_hint_options,
    check_shape,
    crop,
    frame_dirs,
    read_intrinsics_file,
    require_file,
)
from vpp4dc.datasets.sample import DatasetSample
from vpp4dc.errors import DataFileError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.io import read_depth, read_image

__all__ = ["KITTI_BASELINE", "KITTI_CROPS", "KittiDC", "crop_window"]

#: Crop names accepted by :class:`KittiDC`.
KITTI_CROPS: tuple[str, ...] = ("none", "benchmark", "paper")
#: Suggested virtual baseline for KITTI (the real stereo rig's 0.54 m).
KITTI_BASELINE = 0.54
BENCHMARK_SIZE = (1216, 352)
PAPER_HEIGHT = 240


def crop_window(width: int, height: int, crop_name: str) -> tuple[int, int, int, int]:
    """``(left, top, width, height)`` of a KITTI crop for a ``width x height`` frame.

    Raises:
        DataFileError: the frame is smaller than the crop.
    """
    check_choice(crop_name, KITTI_CROPS, "crop")
    if crop_name == "none":
        return 0, 0, width, height
    cw, ch = BENCHMARK_SIZE
    if width < cw or height < ch:
        raise DataFileError(
            f"crop {crop_name!r} needs a frame of at least {cw}x{ch}, found {width}x{height}"
        )
    left, top = (width - cw) // 2, height - ch
    if crop_name == "paper":
        top, ch = height - PAPER_HEIGHT, PAPER_HEIGHT
    return left, top, cw, ch


def _is_frame(path: Path) -> bool:
    return (path / "groundtruth_depth.png").is_file()


@attrs.define(kw_only=True)
class KittiDC(FrameDataset):
    """Iterate the KITTI DC frames under ``root`` as :class:`DatasetSample` (metres, RGB uint8).

    Attributes:
        root: a frame folder or a folder of frame folders (see the module docs).
        crop: ``"none"``, ``"benchmark"`` (1216x352, default) or ``"paper"`` (1216x240).
        use_velodyne: use ``velodyne_raw.png`` as the sparse input when present (default);
            False always samples hints from the ground truth.
        hints: how to sample hints when there is no velodyne file: ``"random"`` or ``"scanlines"``.
        count, density: number of random hints, or fraction of the valid GT pixels (default
            0.2); at most one.
        lines: number of scan lines for ``hints="scanlines"``.
        seed: seed of the hint sampling (the same for every frame, recorded in ``sampling``).
        baseline: suggested virtual baseline in metres (0.54).
        intrinsics: use these instead of each frame's ``intrinsics.txt``.
    """

    crop: str = "benchmark"
    use_velodyne: bool = True
    hints: str = "random"
    count: int | None = None
    density: float | None = None
    lines: int = 64
    seed: int = 0
    baseline: float = KITTI_BASELINE
    intrinsics: Intrinsics | None = None

    kind = "kitti_dc"

    def _check_options(self) -> None:
        check_choice(self.crop, KITTI_CROPS, "crop")
        check_hint_options(self.hints, self.count, self.density)

    def _discover(self) -> list[tuple[str, Path]]:
        dirs = frame_dirs(self.root, _is_frame, "KITTI DC frame folder (with groundtruth_depth.png)")
        return [(d.name, d) for d in dirs]

    def _load(self, name: str, path: Path) -> DatasetSample:
        image = read_image(require_file(path / "image.png", "KITTI RGB image"))
        h, w = image.shape[:2]
        gt_path = path / "groundtruth_depth.png"
        gt = read_depth(gt_path, format="kitti")
        check_shape(gt_path, gt, (h, w), "ground truth")
        K = self.intrinsics or read_intrinsics_file(path / "intrinsics.txt")
        try:
            left, top, cw, ch = crop_window(w, h, self.crop)
        except DataFileError as exc:
            raise DataFileError(f"{path / 'image.png'}: {exc}") from None
        image, gt = crop(image, left, top, cw, ch), crop(gt, left, top, cw, ch)
        K = K.cropped(left, top)
        velo_path = path / "velodyne_raw.png"
        info: dict[str, object] = {"crop": self.crop, "crop_window": (left, top, cw, ch)}
        if self.use_velodyne and velo_path.is_file():
            velo = read_depth(velo_path, format="kitti")
            check_shape(velo_path, velo, (h, w), "velodyne_raw")
            sparse, sampling = crop(velo, left, top, cw, ch), None
            info["hints_from"] = "velodyne_raw.png"
        else:
            sparse, sampling = self._sample_hints(gt, K, path, default_density=0.2)
            info["hints_from"] = "ground truth (sampled)"
        return DatasetSample(
            name=name,
            image=image,
            sparse_depth=sparse.astype(np.float32),
            gt_depth=gt,
            intrinsics=K,
            baseline=float(self.baseline),
            sampling=sampling,
            kind=self.kind,
            source=str(path),
            info=info,
        )
