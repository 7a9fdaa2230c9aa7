"""NYU Depth V2: frames stored one folder per frame, or the HDF5 files completion papers use.

The ``nyudepthv2/{train,val}/<scene>/<n>.h5`` tree and the official labelled
``nyu_depth_v2_labeled.mat`` are described in [`vpp4dc.datasets.nyu_h5`][vpp4dc.datasets.nyu_h5] (they need
``pip install 'vpp4dc[h5]'``); the reader detects them. The per-frame layout (a frame folder,
or a folder of frame folders):

```text
FRAME/rgb.jpg          RGB 640x480 (any format OpenCV reads, the name must be rgb.jpg/.png)
FRAME/depth.png        uint16, metres = value / 1000 (raw Kinect, 0 = hole)
FRAME/intrinsics.txt   3x3 K (or its 9 values)
```

``protocol="paper"`` (default, the usual NYU depth-completion protocol): resize to 320x240
(RGB with ``INTER_AREA``; depth with nearest neighbour, so no hole ever blends into a valid
depth and no depth is invented between a surface and its background), halve K with
``Intrinsics.scaled(0.5)``, centre-crop 304x228 (``cx -= 8``, ``cy -= 6``), then draw 500
random hints from the ground truth with a seed (``count=``). ``protocol="full"`` keeps the
640x480 frame. The same protocol applies to every layout. Suggested baseline 0.15 m.
"""

from __future__ import annotations

from pathlib import Path

import attrs
import cv2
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
    sample_hints,
)
from vpp4dc.datasets.nyu_h5 import NYU_K, discover_h5, is_h5_layout, read_h5_frame
from vpp4dc.datasets.sample import DatasetSample
from vpp4dc.errors import DataFileError, InputError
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
    """Iterate NYU Depth V2 frames under ``root`` as [`DatasetSample`][vpp4dc.datasets.sample.DatasetSample].

    Attributes:
        root: a frame folder or a folder of frame folders (see the module docs).
        protocol: ``"paper"`` (304x228, default) or ``"full"`` (640x480).
        hints: ``"random"`` (default) or ``"scanlines"``.
        count: number of random hints (default 500); or ``density`` of the valid GT pixels.
        lines: scan lines for ``hints="scanlines"``.
        seed: seed of the hint sampling (recorded in ``sampling``).
        baseline: suggested virtual baseline in metres (0.15).
        intrinsics: use these (for the 640x480 frame) instead of each ``intrinsics.txt``
            (or, for the HDF5 layouts, instead of `NYU_K`).
        split: for a ``nyudepthv2`` tree holding both, ``"val"`` (default) or ``"train"``.
    """

    protocol: str = "paper"
    hints: str = "random"
    count: int | None = None
    density: float | None = None
    lines: int = 64
    seed: int = 0
    baseline: float = NYU_BASELINE
    intrinsics: Intrinsics | None = None
    split: str | None = None
    _index: dict[str, int | None] = attrs.field(factory=dict, init=False, repr=False)

    kind = "nyu"

    def _check_options(self) -> None:
        check_choice(self.protocol, NYU_PROTOCOLS, "protocol")
        check_hint_options(self.hints, self.count, self.density)

    def _discover(self) -> list[tuple[str, Path]]:
        if self.root.exists() and not is_frame(self.root) and is_h5_layout(self.root):
            found = discover_h5(self.root, self.split)
            self._index = {name: index for name, _, index in found}
            return [(name, path) for name, path, _ in found]
        if self.split is not None:
            raise InputError("split= applies to the nyudepthv2 .h5 tree only")
        dirs = frame_dirs(self.root, is_frame, "NYU frame folder (with rgb.jpg and depth.png) nor NYU "
                          ".h5 files (nyudepthv2/{train,val}/<scene>/<n>.h5) nor nyu_depth_v2_labeled.mat")
        return [(d.name, d) for d in dirs]

    def _read(self, name: str, path: Path) -> tuple[NDArray[np.uint8], NDArray[np.float32], Intrinsics, Path]:
        """``(rgb, depth m, K, file named in errors)`` of a frame, as stored."""
        if path.is_file():
            image, gt = read_h5_frame(path, self._index.get(name))
            return image, gt, self.intrinsics or NYU_K, path
        rgb_path = _rgb_path(path) or path / "rgb.jpg"
        image = read_image(rgb_path)
        depth_path = path / "depth.png"
        gt = read_depth(depth_path, format="mm")
        check_shape(depth_path, gt, image.shape[:2], "depth")
        K = self.intrinsics or read_intrinsics_file(path / "intrinsics.txt")
        return image, gt, K, rgb_path

    def _load(self, name: str, path: Path) -> DatasetSample:
        image, gt, K, rgb_path = self._read(name, path)
        info: dict[str, object] = {"protocol": self.protocol}
        if path.is_file():
            info["file"] = path.name if self._index.get(name) is None else f"{path.name}[{self._index[name]}]"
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
