"""A simple layout for your own data.


```text
ROOT/image/NAME.png|jpg|jpeg      RGB (uint8; grey is expanded)
ROOT/sparse/NAME.png|npy|npz|pfm  optional: sparse input depth
ROOT/gt/NAME.png|npy|npz|pfm      optional: ground-truth depth
ROOT/intrinsics.txt               3x3 K (9 numbers) or "fx fy cx cy", for every frame; or
ROOT/intrinsics/NAME.txt          per-frame intrinsics (wins over ROOT/intrinsics.txt)
```

Units: a depth PNG is uint16 with metres = value / 256 (KITTI convention; pass
``png_format="mm"`` for value / 1000); ``.npy`` / ``.npz`` (key ``depth``) / ``.pfm`` hold float
metres. 0 (or NaN/inf) = no measurement. At least one of ``sparse/`` and ``gt/`` must exist.
With ``sparse/`` the file of every image must be there and its points are the hints
(``sampling`` None); ``count=`` / ``density=`` (``vpp4dc eval --hints`` / ``--density``) then
keep a random subset of them, with a seed (``sampling.source == "sparse"``; asking for more
points than a frame has fails that frame, naming both numbers). Without ``sparse/`` the hints
are drawn from ``gt/`` with a seed (random, 5 % of the valid pixels by default; recorded in
``sampling``). Without ``gt/`` the ground truth is all zeros (nothing to evaluate).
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
    listing,
    read_intrinsics_file,
    require_dir,
)
from vpp4dc.datasets.hint_sampling import HintSampling, sample_random_hints
from vpp4dc.datasets.sample import DatasetSample
from vpp4dc.errors import DataFileError, InputError, MissingFileError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.io import read_depth, read_image

__all__ = ["FolderDataset", "IMAGE_EXTENSIONS", "DEPTH_EXTENSIONS"]

IMAGE_EXTENSIONS: tuple[str, ...] = (".png", ".jpg", ".jpeg")
DEPTH_EXTENSIONS: tuple[str, ...] = (".png", ".npy", ".npz", ".pfm")


def looks_like_folder(root: Path) -> bool:
    return (root / "image").is_dir() and ((root / "sparse").is_dir() or (root / "gt").is_dir())


@attrs.define(kw_only=True)
class FolderDataset(FrameDataset):
    """Iterate ``ROOT/image/NAME.*`` frames with their sparse / gt depth (see the module docs).

    Attributes:
        root: the dataset folder.
        png_format: ``"kitti"`` (value / 256, default) or ``"mm"`` (value / 1000) for depth PNGs.
        hints: ``"random"`` or ``"scanlines"`` (only without a ``sparse/`` folder: scan lines are
            drawn from the ground truth).
        count, density: random hints, number or fraction of valid GT pixels (default 0.05); with
            ``sparse/``, number or fraction of the real sparse points kept (default: all).
        lines: scan lines for ``hints="scanlines"``.
        seed: seed of the hint sampling.
        baseline: suggested virtual baseline in metres (default 0.1; pick ~ the scene's scale).
        intrinsics: use these instead of the intrinsics files.
    """

    png_format: str = "kitti"
    hints: str = "random"
    count: int | None = None
    density: float | None = None
    lines: int = 64
    seed: int = 0
    baseline: float = 0.1
    intrinsics: Intrinsics | None = None

    kind = "folder"

    def _check_options(self) -> None:
        check_choice(self.png_format, ("kitti", "mm"), "png_format")
        check_hint_options(self.hints, self.count, self.density)

    def _discover(self) -> list[tuple[str, Path]]:
        require_dir(self.root, "dataset")
        image_dir = self.root / "image"
        if not image_dir.is_dir():
            raise MissingFileError(f"{image_dir}: image folder does not exist (found {listing(self.root)})")
        if not (self.root / "sparse").is_dir() and not (self.root / "gt").is_dir():
            raise MissingFileError(
                f"{self.root / 'sparse'}: neither sparse/ nor gt/ exists; at least one is needed "
                f"(found {listing(self.root)})"
            )
        if self.hints == "scanlines" and (self.root / "sparse").is_dir():
            raise InputError(f"hints='scanlines' draws scan lines from the ground truth, but {self.root / 'sparse'} "
                             "holds the real sparse input (used as it is, or sub-sampled with count= / density=)")
        frames: list[tuple[str, Path]] = []
        seen: dict[str, Path] = {}
        for p in sorted(image_dir.iterdir()):
            if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS:
                if p.stem in seen:
                    raise DataFileError(f"{p}: two images named {p.stem!r} ({seen[p.stem].name}, {p.name})")
                seen[p.stem] = p
                frames.append((p.stem, p))
        if not frames:
            raise DataFileError(f"{image_dir}: no images ({'/'.join(IMAGE_EXTENSIONS)}); found {listing(image_dir)}")
        return frames

    def _depth(self, folder: str, name: str, shape: tuple[int, int]) -> np.ndarray | None:
        d = self.root / folder
        if not d.is_dir():
            return None
        matches = [d / f"{name}{ext}" for ext in DEPTH_EXTENSIONS if (d / f"{name}{ext}").is_file()]
        if not matches:
            raise MissingFileError(
                f"{d / name}.*: no {folder} depth for frame {name!r} (looked for {'/'.join(DEPTH_EXTENSIONS)})"
            )
        if len(matches) > 1:
            raise DataFileError(f"{d}: several {folder} files for {name!r}: {[m.name for m in matches]}")
        p = matches[0]
        depth = read_depth(p, format=self.png_format if p.suffix.lower() == ".png" else None,
                           invalid="error" if folder == "sparse" else "zero")  # as the API refuses them
        check_shape(p, depth, shape, f"{folder} depth")
        return depth

    def _subsample(self, sparse: np.ndarray, name: str) -> tuple[np.ndarray, HintSampling]:
        """A random subset (``count`` / ``density``, ``seed``) of a frame's real sparse points."""
        try:
            kept, rec = sample_random_hints(sparse, count=self.count, density=self.density, seed=self.seed)
        except InputError as exc:  # e.g. more hints asked than the frame has sparse points
            raise DataFileError(f"{self.root / 'sparse' / name}.*: real sparse points of frame {name!r}: {exc}") from None
        return kept, attrs.evolve(rec, source="sparse")

    def _intrinsics(self, name: str) -> Intrinsics:
        if self.intrinsics is not None:
            return self.intrinsics
        per_frame = self.root / "intrinsics" / f"{name}.txt"
        if (self.root / "intrinsics").is_dir():
            return read_intrinsics_file(per_frame)
        shared = self.root / "intrinsics.txt"
        if not shared.is_file():
            raise MissingFileError(f"{shared}: no such file (nor {self.root / 'intrinsics'}/NAME.txt)")
        return read_intrinsics_file(shared)

    def _load(self, name: str, path: Path) -> DatasetSample:
        image = read_image(path)
        shape = image.shape[:2]
        sparse = self._depth("sparse", name, shape)
        gt = self._depth("gt", name, shape)
        K = self._intrinsics(name)
        sampling = None
        info: dict[str, object] = {}
        if gt is None:
            gt = np.zeros(shape, dtype=np.float32)
        if sparse is None:
            sparse, sampling = self._sample_hints(gt, K, path, default_density=0.05)
            info["hints_from"] = "gt (sampled)"
        elif self.count is not None or self.density is not None:
            sparse, sampling = self._subsample(sparse, name)
            info["hints_from"] = "sparse (random subset)"
        else:
            info["hints_from"] = "sparse"
        return DatasetSample(
            name=name,
            image=image,
            sparse_depth=sparse,
            gt_depth=gt,
            intrinsics=K,
            baseline=float(self.baseline),
            sampling=sampling,
            kind=self.kind,
            source=str(path),
            info=info,
        )
