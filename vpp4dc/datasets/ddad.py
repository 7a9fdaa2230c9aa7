"""DDAD: scenes as its devkit lays them out, or the per-frame ``ddad_like`` layout.

The devkit's scene folders (``scene_*.json``, ``calibration/*.json``, ``rgb/CAMERA_XX/``,
``point_cloud/LIDAR/``) are described in [`vpp4dc.datasets.ddad_devkit`][vpp4dc.datasets.ddad_devkit]; the reader
detects them, any camera (``camera=``), and builds the accumulated ground truth from the
``sweeps`` nearest sweeps with the scene's poses. The per-frame layout (a frame folder, or a
folder of frame folders), one camera image and one raw LiDAR sweep:

```text
FRAME/rgb_CAMERA_01.jpg               RGB (1936x1216 for DDAD)
FRAME/lidar_points.npz                key "data": float (N, >=3) x, y, z[, intensity], LiDAR frame, m
FRAME/K_CAMERA_01.txt                 3x3 K
FRAME/T_cam_from_lidar.txt            4x4 (or 3x4) camera-from-LiDAR [R|T]
FRAME/projected_lidar_depth.png       uint16 / 256 (not read: recomputed from the points)
FRAME/accumulated_3sweeps_depth.png   optional, uint16 / 256: three sweeps in this frame
```

The sparse input is the raw sweep projected with [`vpp4dc.geometry.conversions.project_points`][vpp4dc.geometry.conversions.project_points]
(nearest point per pixel), optionally cleaned with [`filter_occluded_points`][vpp4dc.geometry.conversions.filter_occluded_points]
(``filter_occlusions=True``). Input and ground truth come from the same sensor, so ``gt=``:

* ``"holdout"`` (default): a seeded random ``hint_fraction`` (5 %) of the projected pixels are
  the hints, the other 95 % the ground truth (disjoint); ``sampling`` records
  ``HintSampling("holdout", hints, hints / projected pixels, seed)``.
* ``"accumulated"``: the whole sweep is the input (``sampling`` None) and the 3-sweep map the
  ground truth (per-frame layout: ``accumulated_3sweeps_depth.png``, frames without it are
  skipped; devkit layout: the ``sweeps`` nearest sweeps projected, nearest point per pixel). The 3-sweep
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
from vpp4dc.datasets.ddad_devkit import DevkitFrame, discover_scenes, is_scene_folder
from vpp4dc.datasets.hint_sampling import HintSampling, sample_random_hints
from vpp4dc.datasets.sample import DatasetSample
from vpp4dc.errors import DataFileError, InputError
from vpp4dc.geometry.camera import Extrinsics, Intrinsics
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
    """Iterate DDAD-like frames under ``root`` as [`DatasetSample`][vpp4dc.datasets.sample.DatasetSample] (real LiDAR input).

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
        camera: camera name (in the file names, or the devkit's sensor name), any camera.
        sweeps: devkit layout, ``gt="accumulated"``: how many sweeps (the nearest samples,
            this one included) make the ground truth (3).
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
    sweeps: int = 3
    baseline: float = DDAD_BASELINE
    _devkit: dict[str, DevkitFrame] = attrs.field(factory=dict, init=False, repr=False)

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
        if isinstance(self.sweeps, bool) or not isinstance(self.sweeps, int) or self.sweeps < 2:
            raise InputError(f"sweeps: an integer >= 2 (this sweep and its neighbours), got {self.sweeps!r}")
        if self.gt != "holdout" and (self.density is not None or self.count is not None):
            raise InputError(f"density / count choose the hints of gt='holdout'; gt={self.gt!r} uses every LiDAR pixel")

    def _is_frame(self, path: Path) -> bool:
        return (path / "lidar_points.npz").is_file() and (path / f"rgb_{self.camera}.jpg").is_file()

    def _discover(self) -> list[tuple[str, Path]]:
        if self.root.is_dir() and not self._is_frame(self.root) and (
            is_scene_folder(self.root) or any(is_scene_folder(p) for p in self.root.iterdir())
        ):
            self._devkit = dict(discover_scenes(self.root, self.camera, sweeps=self.sweeps))
            return [(name, f.image) for name, f in self._devkit.items()]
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

    def _read_frame(self, path: Path) -> tuple[NDArray[np.uint8], Intrinsics, NDArray[np.float32], int]:
        """``(image, K, projected sweep (H, W) m, number of points)`` of a per-frame folder."""
        image = read_image(path / f"rgb_{self.camera}.jpg")
        K = read_intrinsics_file(path / f"K_{self.camera}.txt")
        t_path = require_file(path / "T_cam_from_lidar.txt", "camera-from-LiDAR transform")
        try:
            T = Extrinsics.from_matrix(np.loadtxt(t_path, dtype=np.float64))
        except (ValueError, InputError, UnicodeDecodeError) as exc:
            raise DataFileError(f"{t_path}: expected a 4x4 or 3x4 [R|T] matrix ({exc})") from None
        points = read_lidar_points(path / "lidar_points.npz")
        try:
            projected = project_points(points, K, image.shape[:2], T)
        except InputError as exc:
            raise DataFileError(f"{path / f'K_{self.camera}.txt'}: {exc}") from None
        return image, K, projected, int(points.shape[0])

    def _read_devkit(self, frame: DevkitFrame) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.float32] | None, int]:
        """``(image, projected sweep, accumulated GT or None, number of points)`` of a devkit frame."""
        image = read_image(frame.image)
        shape = image.shape[:2]
        points = read_lidar_points(frame.lidar)
        try:
            projected = project_points(points, frame.intrinsics, shape, frame.cam_from_lidar)
        except InputError as exc:
            raise DataFileError(f"{frame.image}: {exc} (with the calibration's K)") from None
        if self.gt != "accumulated":
            return image, projected, None, int(points.shape[0])
        if len(frame.sweeps) < 2:
            raise DataFileError(f"{frame.image}: gt='accumulated' needs the scene's poses and >= 2 samples")
        clouds = [points] + [read_lidar_points(p) for p, _ in frame.sweeps[1:]]
        moved = [np.c_[c[:, :3], np.ones(len(c))] @ m.T for c, (_, m) in zip(clouds, frame.sweeps)]
        acc = project_points(np.concatenate([p[:, :3] for p in moved]), frame.intrinsics, shape)
        return image, projected, acc, int(points.shape[0])

    def _load(self, name: str, path: Path) -> DatasetSample:
        acc: NDArray[np.float32] | None = None
        if name in self._devkit:
            frame = self._devkit[name]
            image, projected, acc, n_points = self._read_devkit(frame)
            K = frame.intrinsics
        else:
            image, K, projected, n_points = self._read_frame(path)
        shape = image.shape[:2]
        info: dict[str, object] = {"gt": self.gt, "lidar_points": n_points, "camera": self.camera}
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
            if acc is None:
                acc_path = path / ACCUMULATED
                acc = read_depth(acc_path, format="kitti")
                check_shape(acc_path, acc, shape, "accumulated depth")
            else:
                info["sweeps"] = len(self._devkit[name].sweeps)
            gt, sparse, sampling = acc, projected, None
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
