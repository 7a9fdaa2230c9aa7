"""Plausibility checks for unit mistakes: focal length, depth scale, point units and baseline.

A depth tool fed millimetres as metres, a focal length in mm as pixels, or a baseline that
leaves every hint out of the matcher's range must not return an all-zero or absurd depth
map with no word. The checks here decide, from the numbers alone, whether an input is
*surely* wrong (an [`InputError`][vpp4dc.errors.InputError]) or only *suspicious* (a
``RuntimeWarning``), and name the likely fix.

Thresholds, measured on the real frames in ``../shared/data`` (KITTI DC, NYU v2, DDAD,
Middlebury with the readers' nominal calibration, VOID's calibration;
``tests/test_robustness_units.py::test_real_frames_pass_every_unit_check`` runs the checks
over them):

* focal / image side: 0.58 (KITTI, x), 0.85 (NYU crop), 1.0 (Middlebury nominal), 1.12
  (DDAD), 0.80 (VOID); along y 1.1..2.9. A pinhole image whose side spans more than 174°
  (``f < 0.05 × side``) does not exist: an error (``--focal 4`` on a 1216 px image is 0.003,
  a focal length in mm). Below 0.15 (> 146°) or above 50 (< 1.2°) a warning.
* hint depths: 0.67 m (Middlebury) .. 191 m (DDAD LiDAR), medians 1.2..14 m. Completion
  sensors measure ~1 mm .. ~1000 m: a median outside that is a warning naming the unit it
  looks like (mm, cm, µm, km); outside 10 µm .. 100 km an error.
* hint disparities with the paper's baselines: 3.1 .. 127 px. A hint below
  `MIN_DISPARITY_PX` cannot be resolved by a matcher; when every hint is below it
  (baseline 1e-4 m, depths in mm) that is an error, when most are (or most exceed the
  matcher's range) a warning naming the baseline range that would fit.
"""

from __future__ import annotations

import warnings
from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError

#: ``f / side`` below which a pinhole camera is impossible (the side would span > 174°): an error.
FOCAL_ERROR_LOW = 0.05
#: ``f / side`` below which the focal length is suspicious (> 146°): a warning.
FOCAL_WARN_LOW = 0.15
#: ``f / max(W, H)`` above which the focal length is suspicious (< 1.2° field of view): a warning.
FOCAL_WARN_HIGH = 50.0
#: ``f / max(W, H)`` above which it is surely wrong (< 0.06° field of view): an error.
FOCAL_ERROR_HIGH = 1000.0
#: ``(near, far)`` metres: median hint depths outside it warn (another unit?).
DEPTH_WARN_RANGE = (1e-3, 1e3)
#: ``(near, far)`` metres: median hint depths outside it are an error.
DEPTH_ERROR_RANGE = (1e-5, 1e5)
#: The smallest hint disparity (px) a matcher can resolve.
MIN_DISPARITY_PX = 1.0
#: Units accepted for point arrays (``project_points(unit=)``, ``--points-unit``): metres per unit.
POINT_UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}

#: Depth units a median outside :data:`DEPTH_WARN_RANGE` may be in: (name, metres per unit).
_DEPTH_UNITS = (("millimetres", 1e-3), ("centimetres", 1e-2), ("micrometres", 1e-6), ("kilometres", 1e3))


def check_focal(fx: float, fy: float, shape: tuple[int, ...], name: str = "intrinsics") -> None:
    """Raise or warn when focal lengths ``fx``, ``fy`` (px) cannot be a camera's for an ``(H, W)`` image.

    Error below `FOCAL_ERROR_LOW` × the side (``fx`` vs W, ``fy`` vs H) or above
    `FOCAL_ERROR_HIGH` × the larger side; ``RuntimeWarning`` outside
    `FOCAL_WARN_LOW` .. `FOCAL_WARN_HIGH`. The message gives the field of view
    and the fix for a focal length in mm: ``f_px = f_mm × width_px / sensor_width_mm``.

    Raises:
        InputError: a focal length no pinhole camera has for this image size.
    """
    h, w = int(shape[0]), int(shape[1])
    fix = ("give pixels: f_px = f_mm x width_px / sensor_width_mm (e.g. 4 mm on a 6.4 mm wide sensor of "
           f"{w} px: {4 * w / 6.4:.0f} px), or the K of this image")
    low = min(fx / w, fy / h)
    axis, side, f = ("fx", w, fx) if fx / w <= fy / h else ("fy", h, fy)
    fov = float(np.degrees(2 * np.arctan(side / (2 * f)))) if f > 0 else 180.0
    what = f"{name}: {axis} = {f:.4g} px is {low:.3g} x the image {'width' if axis == 'fx' else 'height'} {side} px"
    if low < FOCAL_ERROR_LOW:
        raise InputError(f"{what} (a field of view of {fov:.1f} deg, beyond any pinhole camera): is it in mm "
                         f"or metres? {fix}")
    high = max(fx, fy) / max(w, h)
    if high > FOCAL_ERROR_HIGH:
        raise InputError(f"{name}: focal length {max(fx, fy):.4g} px is {high:.3g} x the image's larger side "
                         f"{max(w, h)} px (a field of view under 0.06 deg): check its unit and the image size")
    if low < FOCAL_WARN_LOW:
        warnings.warn(f"{what} (a field of view of {fov:.0f} deg): unusual for a pinhole camera; if it is in mm, "
                      f"{fix}", RuntimeWarning, stacklevel=3)
    elif high > FOCAL_WARN_HIGH:
        warnings.warn(f"{name}: focal length {max(fx, fy):.4g} px is {high:.3g} x the image's larger side "
                      f"{max(w, h)} px (a field of view of {np.degrees(2 * np.arctan(0.5 / high)):.2f} deg): "
                      "unusual; check its unit and that K belongs to this image size", RuntimeWarning, stacklevel=3)


def depth_unit_hint(median: float) -> str:
    """The unit a median depth of ``median`` "metres" outside `DEPTH_WARN_RANGE` looks like,
    as a phrase ("they look like millimetres: 13.8 m"), or "" when none fits."""
    lo, hi = DEPTH_WARN_RANGE
    for unit, scale in _DEPTH_UNITS:
        z = median * scale
        if not lo <= median <= hi and 0.1 <= z <= 300.0:
            return f"they look like {unit} (median {z:.3g} m in metres)"
    return ""


def _median(z: NDArray[np.float64]) -> float:
    """``np.median`` of a non-empty 1-D array, by partition: the same value, without the import of
    ``numpy.ma`` that np.median's first call costs (~40 ms of a fresh process)."""
    mid = np.partition(z, [(z.size - 1) // 2, z.size // 2])
    return float(0.5 * (mid[(z.size - 1) // 2] + mid[z.size // 2]))


def check_depth_scale(depths: Any, name: str = "sparse_depth") -> None:
    """Raise or warn when hint depths (metres, > 0) cannot be a depth sensor's.

    The median must lie in `DEPTH_ERROR_RANGE` (else an error) and should lie in
    `DEPTH_WARN_RANGE` (else a ``RuntimeWarning``); both name the unit it looks like.
    No single hint may lie beyond 100 km (it would widen the plausible range of the frame,
    [`plausible_depth_range`][vpp4dc.completion.pipeline.plausible_depth_range], to admit any matcher output);
    single near hints are left to the range check of the pipeline, which drops them.

    Raises:
        InputError: a median hint depth beyond 100 km or below 10 µm, or any hint beyond 100 km.
    """
    z = np.asarray(depths, dtype=np.float64).ravel()
    if z.size == 0:
        return
    med = _median(z)
    hint = depth_unit_hint(med)
    what = (f"{name}: the median hint depth is {med:.3g} m ({z.min():.3g}..{z.max():.3g} m over {z.size} hints)"
            + (f"; {hint}" if hint else ""))
    fix = "give depth in metres (read_depth(format=...), --sparse-format mm, --points-unit)"
    if not DEPTH_ERROR_RANGE[0] <= med <= DEPTH_ERROR_RANGE[1]:
        raise InputError(f"{what}: no depth sensor measures that; {fix}")
    far = int((z > DEPTH_ERROR_RANGE[1]).sum())
    if far:
        raise InputError(f"{name}: {far} of {z.size} hints lie farther than {DEPTH_ERROR_RANGE[1]:g} m (the farthest "
                         f"{z.max():.3g} m, the median {med:.3g} m): no depth sensor measures that; drop them (0 = no "
                         f"measurement) or {fix}")
    if not DEPTH_WARN_RANGE[0] <= med <= DEPTH_WARN_RANGE[1]:
        warnings.warn(f"{what}: outside the {DEPTH_WARN_RANGE[0]:g}..{DEPTH_WARN_RANGE[1]:g} m of depth "
                      "sensors; check the depth unit", RuntimeWarning, stacklevel=3)


def points_in_metres(points: Any, unit: str | None, name: str = "points") -> NDArray[np.float64]:
    """``points`` as float64 metres: a float array in ``unit`` (None = metres); an integer array
    needs an explicit ``unit`` from `POINT_UNITS` (raw integer points are cm, mm or sensor
    counts as often as metres, so they are never guessed).

    Raises:
        InputError: an unknown unit, a non-numeric array, or an integer array without a unit.
    """
    arr = np.asarray(points)
    if unit is not None and unit not in POINT_UNITS:
        raise InputError(f"{name}: unit must be one of {', '.join(POINT_UNITS)}, got {unit!r}")
    if arr.dtype == np.bool_ or arr.dtype.kind not in "fiu":
        raise InputError(f"{name}: expected a numeric (N, 3) array of coordinates, got dtype {arr.dtype}")
    if arr.dtype.kind in "iu" and unit is None:
        raise InputError(f"{name}: an integer array ({arr.dtype}) has no evident unit (metres, cm, mm?): "
                         f"give it explicitly (unit='m', 'cm' or 'mm'; the command line: --points-unit)")
    out = arr.astype(np.float64)
    return out * POINT_UNITS[unit] if unit not in (None, "m") else out


@attrs.frozen
class HintFit:
    """How a frame's hints fit the rig and matcher: the fractions outside ``1 px .. limit`` and
    the baselines that would keep every hint inside.

    Attributes:
        below: fraction of hints with a disparity below `MIN_DISPARITY_PX`.
        above: fraction above ``limit`` (dropped).
        max_disparity: the largest hint disparity, px.
        limit: the matcher's reachable disparity (its ``max_disparity`` or the image width), px.
        baselines: ``(low, high)`` metres keeping every hint within ``1 px .. limit``
            (``low > high`` when their depth span is too wide for any single baseline).
        baseline: the baseline in use, metres.
        median_depth: the hints' median depth, metres.
    """

    below: float
    above: float
    max_disparity: float
    limit: float
    baselines: tuple[float, float]
    baseline: float
    median_depth: float

    def advice(self) -> str:
        """One sentence: the baselines that fit, and the unit the baseline or depths look like."""
        lo, hi = self.baselines
        if lo <= hi:
            text = (f"a baseline of {lo:.3g}..{hi:.3g} m keeps every hint within {MIN_DISPARITY_PX:g}.."
                    f"{self.limit:g} px (this run: {self.baseline:.3g} m)")
            for unit, scale in (("millimetres", 1e-3), ("centimetres", 1e-2)):
                if lo <= self.baseline * scale <= hi and not lo <= self.baseline <= hi:
                    text += f"; {self.baseline:g} looks like {unit} ({self.baseline * scale:g} m)"
                    break
        else:
            text = (f"the hints' depths span more than {self.limit:g}x, so no single baseline keeps them all within "
                    f"{MIN_DISPARITY_PX:g}..{self.limit:g} px; {hi:.3g} m keeps every one reachable "
                    f"(this run: {self.baseline:.3g} m)")
        hint = depth_unit_hint(self.median_depth)
        return f"check the depth unit: {hint}; otherwise {text}" if hint else text


def hint_fit(disparity: Any, focal: float, baseline: float, limit: float) -> HintFit:
    """The [`HintFit`][vpp4dc.geometry.units.HintFit] of hints with disparities ``disparity`` (px, > 0) for a rig of
    ``focal`` px and ``baseline`` m and a matcher reaching ``limit`` px."""
    d = np.asarray(disparity, dtype=np.float64).ravel()
    if d.size == 0:
        return HintFit(0.0, 0.0, 0.0, limit, (0.0, 0.0), baseline, float("nan"))
    z = baseline * focal / d
    zmin, zmax = float(z.min()), float(z.max())
    return HintFit(below=float((d < MIN_DISPARITY_PX).mean()), above=float((d > limit).mean()),
                   max_disparity=float(d.max()), limit=float(limit),
                   baselines=(MIN_DISPARITY_PX * zmax / focal, limit * zmin / focal), baseline=float(baseline),
                   median_depth=_median(z))
