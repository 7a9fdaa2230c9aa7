"""VOID (Visual-Inertial Odometry and Depth) frames: real sparse depth from a RealSense D435i.

Supported layouts (``root`` may be any of the three levels):

```text
ROOT/void_150/ ... void_500/ ... void_1500/     density variants (pick one: variant=)
VARIANT/image/NAME.png                          RGB 640x480
VARIANT/sparse_depth/NAME.png                   uint16, metres = value / 256 (the input)
VARIANT/ground_truth/NAME.png                   uint16, metres = value / 256
VARIANT/validity_map/NAME.png                   optional: sparse depth kept where > 0
VARIANT/K.txt                                   3x3 K (or intrinsics.txt / calibration.json)
VARIANT/intrinsics/NAME.txt                     optional per-frame K (wins over K.txt)
```

or, as in the official release, sequences ``VARIANT/data/SEQUENCE/{image,sparse_depth,
ground_truth,validity_map,K.txt}`` (also ``VARIANT/SEQUENCE/...``); frames are then named
``SEQUENCE/NAME``. A sequence without its own K file uses the variant's, then the root's.

Depth PNGs are uint16 / 256 as stated by the VOID README (not checked against a real VOID
frame here: none is available offline). Lens distortion in ``calibration.json`` is ignored.
The sparse input is real (``sampling`` None). Suggested baseline 0.10 m.
"""

from __future__ import annotations

from pathlib import Path

import attrs
import numpy as np

from vpp4dc.datasets.base import (
    FrameDataset,
    check_choice,
    check_shape,
    listing,
    read_grey,
    read_intrinsics_file,
    require_dir,
)
from vpp4dc.datasets.sample import DatasetSample
from vpp4dc.errors import DataFileError, MissingFileError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.io import read_depth, read_image

__all__ = ["VOID", "VOID_BASELINE", "VOID_VARIANTS"]

#: The density variants (points per frame).
VOID_VARIANTS: tuple[int, ...] = (150, 500, 1500)
VOID_BASELINE = 0.10
_K_NAMES = ("K.txt", "intrinsics.txt", "calibration.json")
_IMAGE_EXT = (".png", ".jpg", ".jpeg")


def _is_group(path: Path) -> bool:
    return (path / "image").is_dir() and (path / "sparse_depth").is_dir()


def variant_dirs(root: Path) -> dict[int, Path]:
    """The ``void_<N>`` sub-folders of ``root``, by density."""
    return {v: root / f"void_{v}" for v in VOID_VARIANTS if (root / f"void_{v}").is_dir()}


def looks_like_void(root: Path) -> bool:
    """True when ``root`` is a VOID root, variant folder or sequence folder."""
    if variant_dirs(root) or _is_group(root):
        return True
    base = root / "data" if (root / "data").is_dir() else root
    try:
        return any(p.is_dir() and _is_group(p) for p in base.iterdir())
    except OSError:
        return False


@attrs.define(kw_only=True)
class VOID(FrameDataset):
    """Iterate VOID frames under ``root`` as [`DatasetSample`][vpp4dc.datasets.sample.DatasetSample] (real sparse input).

    Attributes:
        root: a VOID root (with ``void_150`` / ``void_500`` / ``void_1500``), a variant
            folder or a sequence folder (see the module docs).
        variant: 150, 500 or 1500; needed only when ``root`` holds several variants.
        baseline: suggested virtual baseline in metres (0.10).
        intrinsics: use these instead of the K files.
    """

    variant: int | None = None
    baseline: float = VOID_BASELINE
    intrinsics: Intrinsics | None = None
    _vroot: Path = attrs.field(init=False, default=Path("."), repr=False)

    kind = "void"

    def _check_options(self) -> None:
        if self.variant is not None:
            check_choice(self.variant, VOID_VARIANTS, "variant")

    def _variant_root(self) -> Path:
        require_dir(self.root, "VOID dataset")
        variants = variant_dirs(self.root)
        if not variants:
            if self.variant is not None and f"void_{self.variant}" not in self.root.name:
                raise MissingFileError(
                    f"{self.root / f'void_{self.variant}'}: no such VOID variant folder; "
                    f"found {listing(self.root)}"
                )
            return self.root
        if self.variant is not None:
            if self.variant not in variants:
                raise MissingFileError(
                    f"{self.root / f'void_{self.variant}'}: no such VOID variant folder; found "
                    f"{', '.join(p.name for p in variants.values())}"
                )
            return variants[self.variant]
        if len(variants) > 1:
            raise DataFileError(
                f"{self.root}: holds several VOID variants "
                f"({', '.join(p.name for p in variants.values())}); choose one with variant="
            )
        return next(iter(variants.values()))

    def _discover(self) -> list[tuple[str, Path]]:
        vroot = self._variant_root()
        if _is_group(vroot):
            groups = [("", vroot)]
        else:
            base = vroot / "data" if (vroot / "data").is_dir() else vroot
            groups = [(p.name + "/", p) for p in sorted(base.iterdir()) if p.is_dir() and _is_group(p)]
            if not groups:
                raise DataFileError(
                    f"{vroot}: no VOID frames: expected image/, sparse_depth/ and ground_truth/ "
                    f"here or in data/SEQUENCE/; found {listing(vroot)}"
                )
        self._vroot = vroot
        frames: list[tuple[str, Path]] = []
        for prefix, group in groups:
            for img in sorted((group / "image").iterdir()):
                if img.is_file() and img.suffix.lower() in _IMAGE_EXT:
                    frames.append((prefix + img.stem, img))
        if not frames:
            raise DataFileError(f"{groups[0][1] / 'image'}: no image files (.png/.jpg) in the folder")
        return frames

    def _intrinsics(self, group: Path, stem: str) -> Intrinsics:
        if self.intrinsics is not None:
            return self.intrinsics
        per_frame = group / "intrinsics" / f"{stem}.txt"
        if per_frame.is_file():
            return read_intrinsics_file(per_frame)
        searched = []
        for folder in dict.fromkeys((group, self._vroot, self.root)):
            for name in _K_NAMES:
                if (folder / name).is_file():
                    return read_intrinsics_file(folder / name)
                searched.append(str(folder / name))
        raise MissingFileError(
            f"{per_frame}: no intrinsics for frame {stem!r}; also looked for {', '.join(searched)}"
        )

    def _load(self, name: str, path: Path) -> DatasetSample:
        group, stem = path.parent.parent, path.stem
        image = read_image(path)
        shape = image.shape[:2]

        def depth(folder: str) -> np.ndarray | None:
            p = group / folder / f"{stem}.png"
            if not (group / folder).is_dir():
                return None
            d = read_depth(p, format="kitti")
            check_shape(p, d, shape, folder)
            return d

        sparse = depth("sparse_depth")
        gt = depth("ground_truth")
        if sparse is None:
            raise MissingFileError(f"{group / 'sparse_depth'}: VOID sparse_depth folder does not exist")
        validity_dir = group / "validity_map"
        if validity_dir.is_dir():
            vp = validity_dir / f"{stem}.png"
            valid = read_grey(vp, "validity map")
            check_shape(vp, valid, shape, "validity_map")
            sparse = np.where(valid > 0, sparse, np.float32(0.0)).astype(np.float32)
        if gt is None:
            gt = np.zeros(shape, dtype=np.float32)
        return DatasetSample(
            name=name,
            image=image,
            sparse_depth=sparse,
            gt_depth=gt,
            intrinsics=self._intrinsics(group, stem),
            baseline=float(self.baseline),
            sampling=None,
            kind=self.kind,
            source=str(path),
            info={"variant": self._vroot.name, "hints_from": "sparse_depth (real)"},
        )
