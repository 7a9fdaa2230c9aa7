"""NYU Depth V2 frames stored one folder per frame.

Layout (a frame folder, or a folder of frame folders)::

    FRAME/rgb.jpg          RGB 640x480 (any format OpenCV reads, the name must be rgb.jpg/.png)
    FRAME/depth.png        uint16, metres = value / 1000 (raw Kinect, 0 = hole)
    FRAME/intrinsics.txt   3x3 K (or its 9 values)

``protocol="paper"`` (default, the usual NYU depth-completion protocol): resize to 320x240
(RGB with ``INTER_AREA``; depth with nearest neighbour, so no hole ever blends into a valid
depth and no depth is invented between a surface and its background), halve K with
``Intrinsics.scaled(0.5)``, centre-crop 304x228 (``cx -= 8``, ``cy -= 6``), then draw 500
random hints from the ground truth with a seed (``count=``). ``protocol="full"`` keeps the
640x480 frame. Suggested baseline 0.15 m.
"""

from __future__ import annotations

from pathlib import Path

import attrs
import cv2
import numpy as np

from vpp4dc.datasets.base import (
    FrameDataset,
    check_choice,
    check_hint_options,
    check_shape,
    crop,
    frame_dirs,
    read_intrinsics_file,
    sample_hints,
)
from vpp4dc.datasets.sample import DatasetSample
from vpp4dc.errors import DataFileError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.io import read_depth, read_image

__all__ = ["NYU_BASELINE", "NYU_PROTOCOLS", "NYUv2"]

NYU_PROTOCOLS: tuple[str, ...] = ("paper", "full")
NYU_BASELINE = 0.15
FULL_SIZE = (640, 480)
HALF_SIZE = (320, 240)
CROP_SIZE = (304, 228)


def _rgb_path(path: Path) -> Path | None:
    for name in ("rgb.jpg", "rgb.png", "rgb.jpeg"):
        if (path / name).is_file():
            return path / name
    return None


def is_frame(path: Path) -> bool:
    """Whether folder ``path`` holds an NYU v2 frame (``depth.png`` and an ``rgb.*`` image)."""
    return (path / "depth.png").is_file() and _rgb_path(path) is not None


@attrs.define(kw_only=True)
class NYUv2(FrameDataset):
    """Iterate NYU Depth V2 frames under ``root`` as :class:`DatasetSample`.

    Attributes:
        root: a frame folder or a folder of frame folders (see the module docs).
        protocol: ``"paper"`` (304x228, default) or ``"full"`` (640x480).
        hints: ``"random"`` (default) or ``"scanlines"``.
        count: number of random hints (default 500); or ``density`` of the valid GT pixels.
        lines: scan lines for ``hints="scanlines"``.
        seed: seed of the hint sampling (recorded in ``sampling``).
        baseline: suggested virtual baseline in metres (0.15).
        intrinsics: use these (for the 640x480 frame) instead of each ``intrinsics.txt``.
    """

    protocol: str = "paper"
    hints: str = "random"
    count: int | None = None
    density: float | None = None
    lines: int = 64
    seed: int = 0
    baseline: float = NYU_BASELINE
    intrinsics: Intrinsics | None = None

    kind = "nyu"

    def _check_options(self) -> None:
        check_choice(self.protocol, NYU_PROTOCOLS, "protocol")
        check_hint_options(self.hints, self.count, self.density)

    def _discover(self) -> list[tuple[str, Path]]:
        dirs = frame_dirs(self.root, is_frame, "NYU frame folder (with rgb.jpg and depth.png)")
        return [(d.name, d) for d in dirs]

    def _load(self, name: str, path: Path) -> DatasetSample:
        rgb_path = _rgb_path(path) or path / "rgb.jpg"
        image = read_image(rgb_path)
        depth_path = path / "depth.png"
        gt = read_depth(depth_path, format="mm")
        check_shape(depth_path, gt, image.shape[:2], "depth")
        K = self.intrinsics or read_intrinsics_file(path / "intrinsics.txt")
        info: dict[str, object] = {"protocol": self.protocol}
        if self.protocol == "paper":
            h, w = image.shape[:2]
            if (w, h) != FULL_SIZE:
                raise DataFileError(
                    f"{rgb_path}: protocol 'paper' expects a 640x480 frame, found {w}x{h}; "
                    "use protocol='full'"
                )
            image = np.asarray(cv2.resize(image, HALF_SIZE, interpolation=cv2.INTER_AREA), dtype=np.uint8)
            gt = np.asarray(cv2.resize(gt, HALF_SIZE, interpolation=cv2.INTER_NEAREST), dtype=np.float32)
            K = K.scaled(0.5)
            left = (HALF_SIZE[0] - CROP_SIZE[0]) // 2
            top = (HALF_SIZE[1] - CROP_SIZE[1]) // 2
            image = crop(image, left, top, *CROP_SIZE)
            gt = crop(gt, left, top, *CROP_SIZE)
            K = K.cropped(left, top)
            info["crop_window"] = (left, top, *CROP_SIZE)
        count = self.count if (self.count is not None or self.density is not None) else 500
        sparse, sampling = sample_hints(
            gt,
            method=self.hints,
            count=None if self.hints == "scanlines" else count,
            density=self.density,
            seed=self.seed,
            lines=self.lines,
            intrinsics=K,
            where=path,
        )
        return DatasetSample(
            name=name,
            image=np.ascontiguousarray(image, dtype=np.uint8),
            sparse_depth=sparse,
            gt_depth=gt.astype(np.float32),
            intrinsics=K,
            baseline=float(self.baseline),
            sampling=sampling,
            kind=self.kind,
            source=str(path),
            info=info,
        )
