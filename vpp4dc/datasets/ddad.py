"""DDAD-style frames (the ``ddad_like`` layout): one camera image and one raw LiDAR sweep.

Layout (a frame folder, or a folder of frame folders)::

    FRAME/rgb_CAMERA_01.jpg               RGB (1936x1216 for DDAD)
    FRAME/lidar_points.npz                key "data": float (N, >=3) x, y, z[, intensity], LiDAR frame, m
    FRAME/K_CAMERA_01.txt                 3x3 K
    FRAME/T_cam_from_lidar.txt            4x4 (or 3x4) camera-from-LiDAR [R|T]
    FRAME/projected_lidar_depth.png       uint16 / 256 (not read: recomputed from the points)
    FRAME/accumulated_3sweeps_depth.png   optional, uint16 / 256: three sweeps in this frame

The sparse input is the raw sweep projected with :func:`vpp4dc.geometry.conversions.project_points`
(nearest point per pixel), optionally cleaned with :func:`~vpp4dc.geometry.conversions.filter_occluded_points`
(``filter_occlusions=True``). Input and ground truth come from the same sensor, so ``gt=``:

* ``"holdout"`` (default): a seeded random ``hint_fraction`` (5 %) of the projected pixels are
  the hints, the other 95 % the ground truth (disjoint); ``sampling`` records
  ``HintSampling("holdout", hints, hints / projected pixels, seed)``.
* ``"accumulated"``: the whole sweep is the input (``sampling`` None) and the 3-sweep map the
  ground truth; frames without ``accumulated_3sweeps_depth.png`` are skipped. The 3-sweep
  map contains every pixel of the single sweep (at the nearest depth over the sweeps), so
  ``exclude_hints_from_gt=True`` drops those pixels from the ground truth.

Suggested baseline 0.30 m. The camera name is ``camera=`` (default ``"CAMERA_01"``).
"""

from __future__ import annotations

from pathlib import Path

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.datasets.base import (
    FrameDataset,
    check_choice,
    check_shape,
    frame_dirs,
    listing,
    read_intrinsics_file,
    require_file,
)
from vpp4dc.datasets.hint_sampling import HintSampling, sample_random_hints
from vpp4dc.datasets.sample import DatasetSample
from vpp4dc.errors import DataFileError, InputError
from vpp4dc.geometry.camera import Extrinsics
from vpp4dc.geometry.conversions import filter_occluded_points, project_points
from vpp4dc.io import read_depth, read_image

__all__ = ["DDAD", "DDAD_BASELINE", "DDAD_GT", "read_lidar_points"]

DDAD_GT: tuple[str, ...] = ("holdout", "accumulated")
DDAD_BASELINE = 0.30
ACCUMULATED = "accumulated_3sweeps_depth.png"


def read_lidar_points(path: Path) -> NDArray[np.float64]:
    """``(N, >=3)`` float64 points from an ``.npz`` (key ``data``) or ``.npy`` file."""
    require_file(path, "LiDAR points")
    try:
        loaded = np.load(path, allow_pickle=False)
        if isinstance(loaded, np.ndarray):
            pts = loaded
        else:
            with loaded as npz:
                if "data" not in npz.files:
                    raise DataFileError(f"{path}: no array 'data' in the archive (found {npz.files})")
                pts = npz["data"]
    except DataFileError:
        raise
    except Exception as exc:  # numpy's parsers raise many kinds (ValueError, BadZipFile, zlib.error...)
        raise DataFileError(f"{path}: cannot be read as .npz/.npy points ({type(exc).__name__}: {exc})") from None
    if pts.ndim != 2 or pts.shape[1] < 3 or pts.dtype.kind != "f":
        raise DataFileError(
            f"{path}: expected float (N, >=3) points (x, y, z[, intensity]), found {pts.dtype} {pts.shape}"
        )
    return np.asarray(pts, dtype=np.float64)


@attrs.define(kw_only=True)
class DDAD(FrameDataset):
    """Iterate DDAD-like frames under ``root`` as :class:`DatasetSample` (real LiDAR input).

    Attributes:
        root: a frame folder or a folder of frame folders (see the module docs).
        gt: ``"holdout"`` (default) or ``"accumulated"``.
        hint_fraction: for ``"holdout"``, the fraction (0, 1) of projected pixels used as hints.
        density: the same as ``hint_fraction`` (what ``vpp4dc eval --density`` sets).
        count: for ``"holdout"``, use exactly this many projected pixels as hints instead
            (``vpp4dc eval --hints N``); the other projected pixels are the ground truth.
        seed: seed of the hold-out split.
        filter_occlusions: drop see-through LiDAR points before anything else (off by default).
        occlusion_window, occlusion_threshold: parameters of that filter (7 px, 1 m).
        exclude_hints_from_gt: for ``"accumulated"``, remove the hint pixels from the GT.
        camera: camera name in the file names.
        baseline: suggested virtual baseline in metres (0.30).
    """

    gt: str = "holdout"
    hint_fraction: float = 0.05
    density: float | None = None
    count: int | None = None
    seed: int = 0
    filter_occlusions: bool = False
    occlusion_window: int = 7
    occlusion_threshold: float = 1.0
    exclude_hints_from_gt: bool = False
    camera: str = "CAMERA_01"
    baseline: float = DDAD_BASELINE

    kind = "ddad"

    def _check_options(self) -> None:
        check_choice(self.gt, DDAD_GT, "gt")
        if not (0 < self.hint_fraction < 1):
            raise InputError(f"hint_fraction: must lie in (0, 1), got {self.hint_fraction!r}")
        if self.density is not None and not (0 < self.density < 1):
            raise InputError(f"density: must lie in (0, 1), got {self.density!r}")
        if self.count is not None and (isinstance(self.count, bool) or not isinstance(self.count, int)
                                       or self.count < 1):
            raise InputError(f"count: an integer >= 1, got {self.count!r}")
        if self.density is not None and self.count is not None:
            raise InputError("give density or count, not both")
        if self.gt != "holdout" and (self.density is not None or self.count is not None):
            raise InputError(f"density / count choose the hints of gt='holdout'; gt={self.gt!r} uses every LiDAR pixel")

    def _is_frame(self, path: Path) -> bool:
        return (path / "lidar_points.npz").is_file() and (path / f"rgb_{self.camera}.jpg").is_file()

    def _discover(self) -> list[tuple[str, Path]]:
        dirs = frame_dirs(
            self.root, self._is_frame, f"DDAD frame folder (with rgb_{self.camera}.jpg and lidar_points.npz)"
        )
        if self.gt == "accumulated":
            dirs = [d for d in dirs if (d / ACCUMULATED).is_file()]
            if not dirs:
                raise DataFileError(
                    f"{self.root}: gt='accumulated' needs {ACCUMULATED} in a frame folder; none has it "
                    f"(found {listing(self.root)})"
                )
        return [(d.name, d) for d in dirs]

    def _load(self, name: str, path: Path) -> DatasetSample:
        image = read_image(path / f"rgb_{self.camera}.jpg")
        shape = image.shape[:2]
        K = read_intrinsics_file(path / f"K_{self.camera}.txt")
        t_path = require_file(path / "T_cam_from_lidar.txt", "camera-from-LiDAR transform")
        try:
            T = Extrinsics.from_matrix(np.loadtxt(t_path, dtype=np.float64))
        except (ValueError, InputError, UnicodeDecodeError) as exc:
            raise DataFileError(f"{t_path}: expected a 4x4 or 3x4 [R|T] matrix ({exc})") from None
        points = read_lidar_points(path / "lidar_points.npz")
        try:
            projected = project_points(points, K, shape, T)
        except InputError as exc:
            raise DataFileError(f"{path / f'K_{self.camera}.txt'}: {exc}") from None
        info: dict[str, object] = {"gt": self.gt, "lidar_points": int(points.shape[0])}
        if self.filter_occlusions:
            projected = filter_occluded_points(
                projected, window=self.occlusion_window, threshold=self.occlusion_threshold
            )
            info["occlusion_filter"] = (self.occlusion_window, self.occlusion_threshold)
        n_proj = int((projected > 0).sum())
        info["projected_pixels"] = n_proj
        sampling: HintSampling | None
        if self.gt == "holdout":
            if n_proj < 2:
                raise DataFileError(f"{path}: only {n_proj} LiDAR pixel(s) land in the image; cannot split")
            if self.count is not None:
                if self.count >= n_proj:
                    raise DataFileError(f"{path}: count={self.count} hints, but only {n_proj} LiDAR pixels land in "
                                        "the image (some must remain as ground truth)")
                sparse, rec = sample_random_hints(projected, count=self.count, seed=self.seed)
            else:
                fraction = self.hint_fraction if self.density is None else self.density
                sparse, rec = sample_random_hints(projected, density=fraction, seed=self.seed)
            gt = np.where(sparse > 0, np.float32(0.0), projected).astype(np.float32)
            sampling = HintSampling("holdout", rec.count, rec.density, rec.seed)
            info.update({"hint_pixels": rec.count, "gt_pixels": int((gt > 0).sum())})
        else:
            acc_path = path / ACCUMULATED
            gt = read_depth(acc_path, format="kitti")
            check_shape(acc_path, gt, shape, "accumulated depth")
            sparse, sampling = projected, None
            if self.exclude_hints_from_gt:
                gt = np.where(sparse > 0, np.float32(0.0), gt).astype(np.float32)
            info.update({"hint_pixels": n_proj, "gt_pixels": int((gt > 0).sum())})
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
