"""Middlebury stereo scenes with ground-truth disparity (2001, 2003, 2005/2006, 2014).

``root`` is a scene folder or a folder of scene folders; each scene's version is told by its
files:

* **2001 / 2003** (``imL.png``, ``imR.png``, ``groundtruth.png``, ``info.txt``): 8-bit ground
  truth (grey palettes are read as their grey values), disparity px = value / scale, with
  the scale on the first line of ``info.txt`` or, failing that, the published one (tsukuba
  16, venus / sawtooth 8, teddy / cones 4); value 0 = unknown. Masks ``nonocc.png``,
  ``all.png``, ``disc.png`` (255 = evaluated) go to ``masks``; ``gt_mask="all"`` (default)
  keeps the ground truth inside ``all.png`` only (the border strip is not ground truth).
* **2005 / 2006** (``view1.png``, ``view5.png``, ``disp1.png``): 8-bit disparity, value / 1 for
  full size, / 2 for half size, / 3 for third size: taken from the folder name (``full``,
  ``half``, ``third``), else from the width (> 1000 px full, > 550 half, else third), or
  ``disparity_scale=``; 0 = unknown.
* **2014** (``im0.png``, ``im1.png``, ``disp0.pfm`` or ``disp0GT.pfm``, ``calib.txt``): float
  disparity (inf = unknown) and a calibrated rig: metric depth ``z = f * B / (d + doffs)``
  (``B`` the calib.txt baseline in mm, stored here in metres); ``mask0nocc.png`` (255) goes
  to ``masks["nonocc"]``.

2001-2006 publish no calibration. Their ``gt_depth`` comes from a **nominal rig**: focal
``f = image width`` px (``nominal_focal=``), baseline ``B = 0.1`` m (``nominal_baseline=``),
``doffs = 0``, principal point at the image centre, so ``z = f * B / d``. Such samples have
``metric=False`` and a ``rig_note`` saying so; their suggested virtual baseline is ``B``, so
a virtual disparity equals the scene's real disparity: compare results in disparity
(``gt_disparity``). Hints are drawn from the ground truth with a seed (5 % by default).
"""

from __future__ import annotations

import re
from pathlib import Path

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.datasets.base import (
    FrameDataset,
    check_choice,
    check_hint_options,
    check_shape,
    frame_dirs,
    read_grey,
    read_text_file,
)
from vpp4dc.datasets.sample import DatasetSample
from vpp4dc.errors import DataFileError, InputError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.geometry.conversions import disparity_to_depth
from vpp4dc.io import read_image, read_pfm

__all__ = [
    "GT_MASKS",
    "KNOWN_SCALES",
    "Middlebury",
    "NOMINAL_BASELINE",
    "middlebury_version",
    "read_calib",
]

#: Disparity scale of the 2001/2003 ground truth by scene, used when info.txt is missing.
KNOWN_SCALES: dict[str, int] = {"tsukuba": 16, "venus": 8, "sawtooth": 8, "teddy": 4, "cones": 4}
#: Baseline of the nominal rig used for the uncalibrated scenes, metres.
NOMINAL_BASELINE = 0.1
#: ``gt_mask`` choices.
GT_MASKS: tuple[str, ...] = ("none", "all", "nonocc", "disc")


def middlebury_version(path: Path) -> str | None:
    """``"2001/2003"``, ``"2005/2006"``, ``"2014"`` for a scene folder, or None."""
    if (path / "imL.png").is_file() and (path / "groundtruth.png").is_file():
        return "2001/2003"
    if (path / "view1.png").is_file() and (path / "disp1.png").is_file():
        return "2005/2006"
    if (path / "im0.png").is_file() and (
        (path / "disp0.pfm").is_file() or (path / "disp0GT.pfm").is_file()
    ):
        return "2014"
    return None


def read_calib(path: Path) -> dict[str, object]:
    """Parse a Middlebury 2014 ``calib.txt`` (``cam0=[f 0 cx; 0 f cy; 0 0 1]``, ``baseline=`` mm, ...)."""
    out: dict[str, object] = {}
    for line in read_text_file(path, "Middlebury calibration").splitlines():
        if "=" not in line:
            continue
        key, value = (s.strip() for s in line.split("=", 1))
        if value.startswith("["):
            try:
                nums = [float(t) for t in re.split(r"[\s;\[\]]+", value) if t]
            except ValueError:
                raise DataFileError(f"{path}: {key} should be a 3x3 matrix of numbers, found {value[:80]!r}") from None
            if len(nums) != 9:
                raise DataFileError(f"{path}: {key} should be a 3x3 matrix, found {len(nums)} numbers")
            out[key] = np.array(nums).reshape(3, 3)
        else:
            try:
                out[key] = float(value)
            except ValueError:
                out[key] = value
    for key in ("cam0", "baseline", "doffs"):
        if key not in out:
            raise DataFileError(f"{path}: missing {key}= (found keys {sorted(out)})")
    return out


def _scene_key(name: str) -> str:
    return re.sub(r"^\d{4}[_-]?", "", name.lower())


@attrs.define(kw_only=True)
class Middlebury(FrameDataset):
    """Iterate Middlebury scenes under ``root`` as [`DatasetSample`][vpp4dc.datasets.sample.DatasetSample] (see the module docs).

    Attributes:
        root: a scene folder or a folder of scene folders.
        gt_mask: ``"all"`` (default), ``"nonocc"``, ``"disc"`` or ``"none"``: keep the 2001/2003
            ground truth inside that mask only (ignored where the mask file is absent).
        hints: ``"random"`` (default) or ``"scanlines"``.
        count, density: random hints, number or fraction of the valid GT pixels (default 0.05).
        lines: scan lines for ``hints="scanlines"``.
        seed: seed of the hint sampling.
        disparity_scale: override the divisor of the 8-bit disparity maps.
        nominal_focal: focal of the nominal rig, px (default: the image width).
        nominal_baseline: baseline of the nominal rig, metres (0.1).
    """

    gt_mask: str = "all"
    hints: str = "random"
    count: int | None = None
    density: float | None = None
    lines: int = 64
    seed: int = 0
    disparity_scale: float | None = None
    nominal_focal: float | None = None
    nominal_baseline: float = NOMINAL_BASELINE

    kind = "middlebury"

    def _check_options(self) -> None:
        check_choice(self.gt_mask, GT_MASKS, "gt_mask")
        check_hint_options(self.hints, self.count, self.density)
        if self.disparity_scale is not None and not self.disparity_scale > 0:
            raise InputError(f"disparity_scale: must be > 0, got {self.disparity_scale!r}")
        if not self.nominal_baseline > 0:
            raise InputError(f"nominal_baseline: must be > 0 m, got {self.nominal_baseline!r}")

    def _discover(self) -> list[tuple[str, Path]]:
        dirs = frame_dirs(
            self.root,
            lambda p: middlebury_version(p) is not None,
            "Middlebury scene (imL.png + groundtruth.png, view1.png + disp1.png, or im0.png + disp0.pfm)",
        )
        return [(d.name, d) for d in dirs]

    # -- per version
    def _scale_2001(self, path: Path) -> float:
        if self.disparity_scale is not None:
            return float(self.disparity_scale)
        info = path / "info.txt"
        if info.is_file():
            first = (read_text_file(info, "Middlebury info").split() or [""])[0]
            try:
                scale = float(first)
            except ValueError:
                raise DataFileError(f"{info}: first line should be the disparity scale, found {first!r}") from None
            if scale <= 0:
                raise DataFileError(f"{info}: disparity scale must be > 0, found {scale:g}")
            return scale
        key = _scene_key(path.name)
        for scene, scale in KNOWN_SCALES.items():
            if scene in key:
                return float(scale)
        raise DataFileError(
            f"{info}: missing, and {path.name!r} is not a scene of known scale {sorted(KNOWN_SCALES)}; "
            "pass disparity_scale="
        )

    def _scale_2005(self, path: Path, width: int) -> float:
        if self.disparity_scale is not None:
            return float(self.disparity_scale)
        name = path.name.lower()
        for word, scale in (("third", 3.0), ("half", 2.0), ("full", 1.0)):
            if word in name:
                return scale
        return 1.0 if width > 1000 else 2.0 if width > 550 else 3.0

    def _masks(self, path: Path, shape: tuple[int, int], names: dict[str, str]) -> dict[str, NDArray[np.bool_]]:
        masks: dict[str, NDArray[np.bool_]] = {}
        for key, file in names.items():
            p = path / file
            if p.is_file():
                m = read_grey(p, f"{key} mask")
                check_shape(p, m, shape, f"{key} mask")
                masks[key] = m == (65535 if m.dtype == np.uint16 else 255)
        return masks

    def _load(self, name: str, path: Path) -> DatasetSample:
        version = middlebury_version(path)
        info: dict[str, object] = {"version": version}
        if version == "2014":
            image = read_image(path / "im0.png")
            right_path = path / "im1.png"
            disp_path = path / "disp0.pfm" if (path / "disp0.pfm").is_file() else path / "disp0GT.pfm"
            disp = read_pfm(disp_path)
            if disp.ndim != 2:
                raise DataFileError(f"{disp_path}: expected a grey disparity PFM, found {disp.shape[2]} channels")
            check_shape(disp_path, disp, image.shape[:2], "disparity")
            disp = np.where(np.isfinite(disp) & (disp > 0), disp, 0).astype(np.float32)
            calib = read_calib(path / "calib.txt")
            K = Intrinsics.from_matrix(calib["cam0"])
            B = float(calib["baseline"]) / 1000.0  # type: ignore[arg-type]
            doffs = float(calib["doffs"])  # type: ignore[arg-type]
            # z = f·B / (d + doffs) where the disparity is valid (disp > 0), 0 elsewhere
            shifted = np.where(disp > 0, disp.astype(np.float64) + doffs, 0.0)
            gt = disparity_to_depth(shifted, K.fx, B, dtype=np.float32).astype(np.float32, copy=False)
            masks = self._masks(path, disp.shape, {"nonocc": "mask0nocc.png"})
            metric, rig_note, baseline = True, f"calibrated rig (calib.txt: B = {B:.6g} m, doffs = {doffs:g} px)", B
            info.update({"doffs": doffs, "calib_baseline_m": B})
        else:
            if version == "2001/2003":
                image = read_image(path / "imL.png")
                right_path = path / "imR.png"
                gt_path = path / "groundtruth.png"
                raw = read_grey(gt_path, "ground-truth disparity")
                scale = self._scale_2001(path)
                masks_files = {"nonocc": "nonocc.png", "all": "all.png", "disc": "disc.png"}
            else:
                image = read_image(path / "view1.png")
                right_path = path / "view5.png"
                gt_path = path / "disp1.png"
                raw = read_grey(gt_path, "ground-truth disparity")
                scale = self._scale_2005(path, image.shape[1])
                masks_files = {}
            check_shape(gt_path, raw, image.shape[:2], "ground-truth disparity")
            disp = (raw.astype(np.float32) / np.float32(scale)).astype(np.float32)
            masks = self._masks(path, disp.shape, masks_files)
            if self.gt_mask != "none" and self.gt_mask in masks:
                disp = np.where(masks[self.gt_mask], disp, np.float32(0.0)).astype(np.float32)
                info["gt_mask"] = self.gt_mask
            h, w = disp.shape
            f = float(self.nominal_focal) if self.nominal_focal is not None else float(w)
            B = float(self.nominal_baseline)
            K = Intrinsics.from_focal(f, w, h)
            gt = disparity_to_depth(disp, f, B, dtype=np.float32).astype(np.float32, copy=False)
            metric, baseline = False, B
            rig_note = (
                f"nominal rig (f = {f:g} px, B = {B:g} m, doffs = 0): depth not metric, "
                "compare in disparity"
            )
            info["disparity_scale"] = scale
        right = read_image(right_path) if right_path.is_file() else None
        sparse, sampling = self._sample_hints(gt, K, path, default_density=0.05)
        return DatasetSample(
            name=name,
            image=image,
            sparse_depth=sparse,
            gt_depth=gt,
            intrinsics=K,
            baseline=baseline,
            sampling=sampling,
            kind=self.kind,
            source=str(path),
            metric=metric,
            gt_disparity=disp,
            rig_note=rig_note,
            masks=masks,
            right_image=right,
            info=info,
        )
