"""KITTI Depth Completion: the benchmark's own trees, or frames stored one folder per frame.

The benchmark's trees as downloaded (``depth_selection/val_selection_cropped``,
``depth_selection/test_depth_completion_anonymous``, ``data_depth_velodyne`` +
``data_depth_annotated`` + the raw images) are described in
[`vpp4dc.datasets.kitti_dc_official`][vpp4dc.datasets.kitti_dc_official]; the reader detects them. The per-frame layout
(a frame folder, or a folder of frame folders):

```text
FRAME/image.png               RGB, usually 1242x375 (uncropped)
FRAME/groundtruth_depth.png   uint16, metres = value / 256, 0 = none
FRAME/velodyne_raw.png        optional, uint16 / 256: the real sparse LiDAR input
FRAME/intrinsics.txt          3x3 K (or its 9 values on one line)
```

When ``velodyne_raw`` is present it is the sparse input (``sampling`` None). Otherwise the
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
from numpy.typing import NDArray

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
from vpp4dc.datasets.kitti_dc_official import (
    KittiFrameFiles,
    discover_official,
    is_official_layout,
    read_calib_cam_to_cam,
)
from vpp4dc.datasets.sample import DatasetSample
from vpp4dc.errors import DataFileError, InputError, MissingFileError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.io import read_depth, read_image

__all__ = ["KITTI_BASELINE", "KITTI_CROPS", "KittiDC", "crop_window", "frame_files", "is_frame"]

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


def is_frame(path: Path) -> bool:
    """Whether ``path`` is a per-frame KITTI DC folder (with ``groundtruth_depth.png``)."""
    return (path / "groundtruth_depth.png").is_file()


def frame_files(path: Path) -> KittiFrameFiles:
    """The files of a per-frame folder (``velodyne`` None when there is no ``velodyne_raw.png``)."""
    velo = path / "velodyne_raw.png"
    return KittiFrameFiles(
        image=path / "image.png",
        gt=path / "groundtruth_depth.png",
        velodyne=velo if velo.is_file() else None,
        intrinsics=path / "intrinsics.txt",
    )


@attrs.define(kw_only=True)
class KittiDC(FrameDataset):
    """Iterate the KITTI DC frames under ``root`` as [`DatasetSample`][vpp4dc.datasets.sample.DatasetSample] (metres, RGB uint8).

    Attributes:
        root: one of the benchmark's trees ([`vpp4dc.datasets.kitti_dc_official`][vpp4dc.datasets.kitti_dc_official]), a frame
            folder or a folder of frame folders (see the module docs).
        crop: ``"none"``, ``"benchmark"`` (1216x352, default; a no-op on the already cropped
            selection folders) or ``"paper"`` (its bottom 1216x240).
        use_velodyne: use ``velodyne_raw`` as the sparse input when present (default);
            False always samples hints from the ground truth.
        hints: how to sample hints when there is no velodyne file: ``"random"`` or ``"scanlines"``.
        count, density: number of random hints, or fraction of the valid GT pixels (default
            0.2: 20 % of the valid GT pixels, which cover 21-23 % of the benchmark crop, so
            about 4.5 % of its pixels, as many as the real velodyne_raw; the README's "5 %"
            rows are ``density=0.05``); at most one.
        lines: number of scan lines for ``hints="scanlines"``.
        seed: seed of the hint sampling (the same for every frame, recorded in ``sampling``).
        baseline: suggested virtual baseline in metres (0.54).
        intrinsics: use these instead of each frame's ``intrinsics.txt`` / calibration.
        split: for ``data_depth_velodyne`` holding both splits, ``"val"`` (default) or ``"train"``.
        raw_root: the folder holding the raw ``<date>/<drive>/image_0X/data`` images of the
            train / val trees (default: beside ``data_depth_velodyne``).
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
    split: str | None = None
    raw_root: str | None = None
    _files: dict[str, KittiFrameFiles] = attrs.field(factory=dict, init=False, repr=False)

    kind = "kitti_dc"

    def _check_options(self) -> None:
        check_choice(self.crop, KITTI_CROPS, "crop")
        check_hint_options(self.hints, self.count, self.density)

    def _discover(self) -> list[tuple[str, Path]]:
        if self.root.is_dir() and not is_frame(self.root) and is_official_layout(self.root):
            found = discover_official(self.root, split=self.split, raw_root=self.raw_root)
        else:
            if self.split is not None or self.raw_root is not None:
                raise InputError("split= / raw_root= apply to the data_depth_velodyne trees only")
            dirs = frame_dirs(self.root, is_frame, "KITTI DC frame folder (with groundtruth_depth.png) "
                              "nor a KITTI DC benchmark tree (val_selection_cropped/, "
                              "test_depth_completion_anonymous/, data_depth_velodyne/)")
            self._files = {d.name: frame_files(d) for d in dirs}
            return [(d.name, d) for d in dirs]
        self._files = dict(found)
        return [(name, files.image) for name, files in found]

    def _read_intrinsics(self, files: KittiFrameFiles) -> Intrinsics:
        if self.intrinsics is not None:
            return self.intrinsics
        if files.intrinsics is not None:
            return read_intrinsics_file(files.intrinsics)
        if files.calib is None:
            raise DataFileError(
                f"{files.image}: no calib_cam_to_cam.txt beside the raw images of this date; "
                "pass intrinsics= (or raw_root=)"
            )
        return read_calib_cam_to_cam(files.calib, files.camera)

    def _read_depths(self, files: KittiFrameFiles, shape: tuple[int, int]) -> tuple[NDArray[np.float32], NDArray[np.float32] | None]:
        """``(gt, velodyne or None)`` at the image's ``shape`` (gt zeros when there is none)."""
        if files.gt is not None:
            gt = read_depth(require_file(files.gt, "KITTI ground truth"), format="kitti")
            check_shape(files.gt, gt, shape, "ground truth")
        else:
            gt = np.zeros(shape, dtype=np.float32)
        velo = None
        if files.velodyne is not None and (self.use_velodyne or files.gt is None):
            velo = read_depth(require_file(files.velodyne, "KITTI velodyne_raw"), format="kitti")
            check_shape(files.velodyne, velo, shape, "velodyne_raw")
        return gt, velo

    def _load(self, name: str, path: Path) -> DatasetSample:
        files = self._files[name]
        if files.missing:
            raise MissingFileError(files.missing[0])
        image = read_image(require_file(files.image, "KITTI RGB image"))
        h, w = image.shape[:2]
        gt, velo = self._read_depths(files, (h, w))
        K = self._read_intrinsics(files)
        try:
            left, top, cw, ch = crop_window(w, h, self.crop)
        except DataFileError as exc:
            raise DataFileError(f"{files.image}: {exc}") from None
        image, gt = crop(image, left, top, cw, ch), crop(gt, left, top, cw, ch)
        K = K.cropped(left, top)
        info: dict[str, object] = {"crop": self.crop, "crop_window": (left, top, cw, ch)}
        if velo is not None and files.velodyne is not None:
            sparse, sampling = crop(velo, left, top, cw, ch), None
            here = files.velodyne.parent == path
            info["hints_from"] = files.velodyne.name if here else f"velodyne_raw/{files.velodyne.name}"
            info["velodyne_raw"] = str(files.velodyne)
        else:
            sparse, sampling = self._sample_hints(gt, K, files.gt or files.image, default_density=0.2)
            info["hints_from"] = "ground truth (sampled)"
        if files.gt is None:
            info["ground_truth"] = "none (benchmark test split)"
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
