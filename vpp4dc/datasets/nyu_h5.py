"""NYU Depth V2 as depth-completion papers use it: HDF5 files (read with the optional ``h5py``).

Two layouts, read by [`vpp4dc.datasets.NYUv2`][vpp4dc.datasets.nyu.NYUv2] (``--kind nyu``, detected):

1. The per-frame ``.h5`` files of Ma & Karaman's sparse-to-dense release, used by most
   completion papers (CSPN, NLSPN, ...):

   ```text
   nyudepthv2/train/<scene>/<n>.h5
   nyudepthv2/val/official/<n>.h5          (the 654 official test frames)
   ```

   each with ``rgb`` uint8 ``(3, 480, 640)`` and ``depth`` float32 ``(480, 640)`` metres.
   Open ``nyudepthv2`` (``split="val"`` by default; ``split="train"``), a split, a scene, one
   folder of ``.h5`` files, or one file. Frames are named ``<scene>_<n>``.

2. The official labelled file ``nyu_depth_v2_labeled.mat`` (MATLAB v7.3, i.e. HDF5):
   ``images`` ``(N, 3, 640, 480)`` uint8 and ``depths`` ``(N, 640, 480)`` float32 metres in
   MATLAB's column-major order (transposed here). Open the file or its folder; frames are
   named ``labeled_<i>`` (0-based, 4 digits).

Neither carries calibration: K is the standard NYU v2 colour camera (`NYU_K`) unless
``intrinsics=`` is given. ``h5py`` comes with ``pip install 'vpp4dc[h5]'``.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpp4dc.datasets.base import listing
from vpp4dc.errors import DataFileError, InputError
from vpp4dc.geometry.camera import Intrinsics

__all__ = ["LABELED_MAT", "NYU_K", "NYU_SPLITS", "discover_h5", "is_h5_layout", "read_h5_frame"]

#: The standard NYU Depth V2 colour-camera intrinsics (640x480), as completion papers use them.
NYU_K = Intrinsics(fx=518.857901, fy=519.469611, cx=325.582449, cy=253.736166)
#: Splits of the ``nyudepthv2`` tree.
NYU_SPLITS: tuple[str, ...] = ("train", "val")
#: File name of the official labelled release.
LABELED_MAT = "nyu_depth_v2_labeled.mat"
FRAME_SHAPE = (480, 640)


def import_h5py(path: Path) -> Any:
    """The ``h5py`` module, or DataFileError naming ``path`` and the extra to install."""
    try:
        h5py = importlib.import_module("h5py")  # optional extra: never imported at vpp4dc's import time
    except ImportError as exc:
        raise DataFileError(
            f"{path}: reading NYU HDF5 files needs h5py: pip install 'vpp4dc[h5]' ({exc})"
        ) from None
    return h5py


def h5_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.glob("*.h5") if p.is_file())


def is_h5_layout(root: Path) -> bool:
    """Whether ``root`` is (or holds, up to two levels down) NYU ``.h5`` files or the labelled ``.mat``."""
    if root.is_file():
        return root.suffix.lower() in (".mat", ".h5")
    if not root.is_dir():
        return False
    if (root / LABELED_MAT).is_file() or h5_in(root):
        return True
    return any(True for _ in root.glob("*/*.h5")) or any(True for _ in root.glob("*/*/*.h5"))


def pick_split(root: Path, split: str | None) -> Path:
    """``root/split`` when ``root`` holds ``train/`` or ``val/`` (``val`` by default), else ``root``."""
    present = [s for s in NYU_SPLITS if (root / s).is_dir()]
    if split is not None and split not in NYU_SPLITS:
        raise InputError(f"split: expected one of {NYU_SPLITS}, got {split!r}")
    if not present:
        if split is not None:
            raise InputError(f"split={split!r}: {root} has no train/ or val/ folder")
        return root
    chosen = split or ("val" if "val" in present else present[0])
    if chosen not in present:
        raise DataFileError(f"{root / chosen}: split folder does not exist (found {listing(root)})")
    return root / chosen


def labeled_count(path: Path) -> int:
    """Number of frames in the labelled ``.mat`` (DataFileError when it is not one)."""
    h5py = import_h5py(path)
    try:
        with h5py.File(path, "r") as f:
            images, depths = f["images"], f["depths"]
            if images.ndim != 4 or depths.ndim != 3 or images.shape[0] != depths.shape[0]:
                raise DataFileError(
                    f"{path}: expected images (N, 3, 640, 480) and depths (N, 640, 480), found "
                    f"{images.shape} and {depths.shape}"
                )
            return int(depths.shape[0])
    except DataFileError:
        raise
    except Exception as exc:  # h5py raises OSError, KeyError, TypeError, AttributeError... on foreign files
        raise DataFileError(
            f"{path}: not the NYU labelled file (MATLAB v7.3 with 'images' and 'depths'): {exc}"
        ) from None


def discover_h5(root: Path, split: str | None = None) -> list[tuple[str, Path, int | None]]:
    """``[(name, file, index)]``: one entry per ``.h5`` file (index None) or per labelled frame.

    Raises:
        DataFileError: nothing to read, or a labelled file that is not one.
    """
    if root.is_file():
        if split is not None:
            raise InputError(f"split={split!r}: a single file has no splits")
        if root.suffix.lower() == ".h5":
            return [(f"{root.parent.name}_{root.stem}", root, None)]
        n = labeled_count(root)
        return [(f"labeled_{i:04d}", root, i) for i in range(n)]
    if (root / LABELED_MAT).is_file() and not any(root.glob("*/*.h5")):
        return discover_h5(root / LABELED_MAT, split)
    base = pick_split(root, split)
    found: list[tuple[str, Path, int | None]] = []
    for f in h5_in(base):
        found.append((f"{base.name}_{f.stem}", f, None))
    for f in sorted(base.glob("*/*.h5")):
        found.append((f"{f.parent.name}_{f.stem}", f, None))
    if not found:
        raise DataFileError(f"{base}: no NYU .h5 frame here or in its scene folders (found {listing(base)})")
    return found


def read_h5_frame(path: Path, index: int | None = None) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """``(rgb (480, 640, 3) uint8, depth (480, 640) float32 m)`` of one ``.h5`` file or labelled frame.

    Non-finite and negative depths become 0 (no measurement).

    Raises:
        DataFileError: h5py missing, unreadable file, missing keys, wrong shapes or dtypes.
    """
    h5py = import_h5py(path)
    try:
        with h5py.File(path, "r") as f:
            if index is None:
                rgb = np.asarray(f["rgb"][()])
                depth = np.asarray(f["depth"][()])
            else:
                rgb = np.asarray(f["images"][index]).transpose(0, 2, 1)
                depth = np.asarray(f["depths"][index]).T
    except Exception as exc:  # h5py raises OSError, KeyError, TypeError, AttributeError... on foreign files
        keys = "'images'/'depths'" if index is not None else "'rgb' and 'depth'"
        raise DataFileError(f"{path}: cannot read an NYU frame with {keys} ({type(exc).__name__}: {exc})") from None
    if rgb.ndim != 3 or rgb.shape[0] != 3 or rgb.dtype != np.uint8:
        raise DataFileError(f"{path}: 'rgb' must be uint8 (3, H, W), found {rgb.dtype} {rgb.shape}")
    if depth.ndim != 2 or depth.dtype.kind != "f" or depth.shape != rgb.shape[1:]:
        raise DataFileError(
            f"{path}: 'depth' must be float (H, W) matching rgb {rgb.shape[1:]}, found {depth.dtype} {depth.shape}"
        )
    d = depth.astype(np.float32)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return np.ascontiguousarray(rgb.transpose(1, 2, 0)), d
