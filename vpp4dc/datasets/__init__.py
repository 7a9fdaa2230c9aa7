"""Dataset readers: iterate the frames of a benchmark folder as [`DatasetSample`][vpp4dc.datasets.sample.DatasetSample] objects.

The public base classes [`FrameDataset`][vpp4dc.datasets.base.FrameDataset] and [`FrameLoader`][vpp4dc.datasets.base.FrameLoader] (module
[`vpp4dc.datasets.base`][vpp4dc.datasets.base]) are what a new reader subclasses; [`sample_random_hints`][vpp4dc.datasets.hint_sampling.sample_random_hints] and
[`sample_scanline_hints`][vpp4dc.datasets.hint_sampling.sample_scanline_hints] draw hints from a dense map; [`motorcycle`][vpp4dc.datasets.embedded.motorcycle] is the embedded
Middlebury sample.

Every reader is a small class with ``__iter__`` (samples, read lazily), ``__len__``,
``names()``, ``load(name)`` and ``ds[i]`` / ``ds["name"]``. Samples are
[`Sample`][vpp4dc.datasets.embedded.Sample] subclasses: uint8 RGB, float32 metres (0 = none), intrinsics
of the returned (cropped / resized) image, a suggested virtual baseline, and the record of
how hints were drawn when the dataset has no real sparse input. See ``docs/datasets.md``.

```pycon
>>> ds = open_dataset("../shared/data/kitti_dc")          # doctest: +SKIP
>>> for sample in ds: ...                                  # doctest: +SKIP

```
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from vpp4dc.datasets.base import (
    HINT_METHODS,
    FrameDataset,
    FrameLoader,
    listing,
    open_reader,
    read_intrinsics_file,
)
from vpp4dc.datasets.ddad import DDAD
from vpp4dc.datasets.ddad_devkit import is_scene_folder as is_ddad_scene
from vpp4dc.datasets.embedded import Sample, motorcycle
from vpp4dc.datasets.folder import FolderDataset, looks_like_folder
from vpp4dc.datasets.hint_sampling import HintSampling, sample_random_hints, sample_scanline_hints
from vpp4dc.datasets.kitti_dc import KittiDC
from vpp4dc.datasets.kitti_dc_official import is_official_layout as is_kitti_official
from vpp4dc.datasets.kitti_dc_official import submission_paths, write_submission
from vpp4dc.datasets.middlebury import Middlebury, middlebury_version
from vpp4dc.datasets.nyu import NYUv2
from vpp4dc.datasets.nyu import is_frame as is_nyu_frame
from vpp4dc.datasets.nyu_h5 import is_h5_layout as is_nyu_h5
from vpp4dc.datasets.sample import DatasetSample
from vpp4dc.datasets.void import VOID, looks_like_void
from vpp4dc.errors import DataFileError, MissingFileError

__all__ = [
    "DATASET_KINDS",
    "DDAD",
    "HINT_METHODS",
    "VOID",
    "DatasetSample",
    "FolderDataset",
    "FrameDataset",
    "FrameLoader",
    "HintSampling",
    "KittiDC",
    "Middlebury",
    "NYUv2",
    "Sample",
    "detect_kind",
    "motorcycle",
    "open_dataset",
    "read_intrinsics_file",
    "sample_random_hints",
    "sample_scanline_hints",
    "submission_paths",
    "write_submission",
]

#: The dataset kinds :func:`open_dataset` knows.
DATASET_KINDS: tuple[str, ...] = ("kitti_dc", "nyu", "void", "middlebury", "ddad", "folder")

READERS: dict[str, type[FrameDataset]] = {
    "kitti_dc": KittiDC,
    "nyu": NYUv2,
    "void": VOID,
    "middlebury": Middlebury,
    "ddad": DDAD,
    "folder": FolderDataset,
}


#: The layouts :func:`detect_kind` recognises, for its error message (details in docs/datasets.md).
KNOWN_LAYOUTS: tuple[str, ...] = (
    "kitti_dc: depth_selection/val_selection_cropped or test_depth_completion_anonymous "
    "({image,velodyne_raw,groundtruth_depth,intrinsics}/), data_depth_velodyne/{train,val}/<drive>/"
    "proj_depth/ (+ data_depth_annotated, raw images), or FRAME/{image,groundtruth_depth}.png",
    "nyu: nyudepthv2/{train,val}/<scene>/<n>.h5, nyu_depth_v2_labeled.mat, or FRAME/{rgb.jpg,depth.png}",
    "ddad: a devkit scene folder (scene_*.json, calibration/, rgb/CAMERA_XX/, point_cloud/LIDAR/) "
    "or FRAME/{rgb_CAMERA_01.jpg,lidar_points.npz}",
    "void: the VOID release (image/, sparse_depth/, ground_truth/ ...)",
    "middlebury: a scene folder (imL.png/imR.png, im0.png/im1.png, view1.png/view5.png ...)",
    "folder: image/ + sparse/ and/or gt/",
)


def _tree_kind(path: Path) -> str | None:
    """The kind of one of the benchmarks' own trees (KITTI DC, NYU .h5, DDAD devkit), or None."""
    if is_kitti_official(path):
        return "kitti_dc"
    if is_ddad_scene(path) or (path.is_dir() and any(is_ddad_scene(p) for p in path.iterdir())):
        return "ddad"
    if is_nyu_h5(path):
        return "nyu"
    return None


def _frame_kind(path: Path) -> str | None:
    """The kind of a single frame / scene folder, or None."""
    if (path / "groundtruth_depth.png").is_file():
        return "kitti_dc"
    if is_nyu_frame(path):
        return "nyu"
    if (path / "lidar_points.npz").is_file():
        return "ddad"
    if middlebury_version(path) is not None:
        return "middlebury"
    return None


def detect_kind(path: str | os.PathLike[str]) -> str:
    """Tell the dataset kind of a folder from its content (the folder itself, then its sub-folders).

    Raises:
        MissingFileError: ``path`` does not exist.
        DataFileError: nothing recognisable, or sub-folders of several kinds.
    """
    root = Path(os.fspath(path))
    if not root.exists():
        raise MissingFileError(f"{root}: dataset folder does not exist")
    if root.is_file() and root.suffix.lower() in (".mat", ".h5"):
        return "nyu"
    if not root.is_dir():
        raise DataFileError(
            f"{root}: a dataset must be a folder (or an NYU .h5 / nyu_depth_v2_labeled.mat file), found a file"
        )
    if looks_like_void(root):
        return "void"
    if looks_like_folder(root):
        return "folder"
    kind = _frame_kind(root) or _tree_kind(root)
    if kind is not None:
        return kind
    kinds: dict[str, list[str]] = {}
    for child in sorted(p for p in root.iterdir() if p.is_dir()):
        k = _frame_kind(child)
        if k is not None:
            kinds.setdefault(k, []).append(child.name)
    if len(kinds) == 1:
        return next(iter(kinds))
    if len(kinds) > 1:
        mixed = "; ".join(f"{k}: {', '.join(v[:3])}" for k, v in kinds.items())
        raise DataFileError(f"{root}: sub-folders of several dataset kinds ({mixed}); open one of them")
    known = "".join(f"\n  - {layout}" for layout in KNOWN_LAYOUTS)
    raise DataFileError(
        f"{root}: not a known dataset layout {DATASET_KINDS} (see docs/datasets.md); found {listing(root)}. "
        f"Known layouts:{known}"
    )


def open_dataset(path: str | os.PathLike[str], kind: str | None = None, **options: Any) -> FrameDataset:
    """Open a dataset folder with the reader for ``kind`` (detected from the content when None).

    Args:
        path: the dataset (or frame) folder.
        kind: one of `DATASET_KINDS`, or None to detect it with `detect_kind`.
        **options: the reader's options (e.g. ``crop="paper"`` for KITTI, ``count=500`` for NYU).

    Raises:
        InputError: unknown ``kind`` or an option the reader does not take.
        MissingFileError, DataFileError: see `detect_kind` and the readers.
    """
    if kind is None:
        kind = detect_kind(path)
    return open_reader(READERS, DATASET_KINDS, kind, path, options)  # type: ignore[return-value]
