"""Depth/disparity conversion, projection of 3-D sensor points, and the LiDAR occlusion filter.

The conversions ``d = b·f / z`` and ``z = b·f / d`` share one rule for what is valid: the
input must be a finite number > 0 **and** the result must be a finite number > 0 in the
output dtype. Everything else gives ``invalid`` (default 0, the sparse-depth convention
"no value"; pass ``invalid=np.nan`` for NaN), never inf and never a negative value:

* 0, negative, NaN or ±inf -> ``invalid``;
* so small that ``b·f / x`` overflows the dtype (e.g. a disparity of 1e-40 px in float32)
  -> ``invalid`` (the reciprocal would be inf);
* so large that ``b·f / x`` underflows to 0 (e.g. 1e300) -> ``invalid``;
* anything else -> ``b·f / x``, computed in float64 and rounded to the dtype.

[`vpp4dc.geometry.rig.VirtualRig`][vpp4dc.geometry.rig.VirtualRig] exposes both with its own ``f`` and ``b``
([`depth_to_disparity`][vpp4dc.geometry.rig.VirtualRig.depth_to_disparity],
[`disparity_to_depth`][vpp4dc.geometry.rig.VirtualRig.disparity_to_depth]).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import DTypeLike, NDArray

from vpp4dc.geometry.camera import Extrinsics, Intrinsics
from vpp4dc.errors import InputError
from vpp4dc.geometry.units import points_in_metres
from vpp4dc.validation import positive_finite


def _reciprocal_scaled(
    values: Any, bf: float, *, dtype: DTypeLike = np.float32, invalid: float = 0.0, name: str = "values"
) -> NDArray[np.floating]:
    """``bf / values`` element-wise with the validity rule of the module doc.

    Args:
        values: any shape, numeric (depth in metres or disparity in pixels).
        bf: ``baseline * focal`` in metre-pixels (> 0, finite).
        dtype: output float dtype; computed in float64 either way.
        invalid: the value written where the input or the result is invalid (0 or NaN).
        name: what ``values`` is, for error messages.

    Returns:
        Same shape as ``values``, ``dtype``.

    Raises:
        InputError: non-numeric ``values``, a non-float ``dtype``, a bad ``bf`` or an
            ``invalid`` that is neither 0 nor NaN.
    """
    arr = np.asarray(values)
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise InputError(f"{name}: dtype {arr.dtype} is not numeric")
    kind = np.dtype(dtype)
    if kind.kind != "f":
        raise InputError(f"dtype: the output must be a float dtype, got {kind}")
    if not (invalid == 0 or np.isnan(invalid)):
        raise InputError(f"invalid: must be 0 or NaN, got {invalid!r}")
    scale = positive_finite(bf, "bf")
    v = arr.astype(np.float64)
    valid = np.isfinite(v) & (v > 0)
    out = np.zeros(v.shape, dtype=np.float64)
    with np.errstate(over="ignore", under="ignore"):
        np.divide(scale, v, out=out, where=valid)
        res = out.astype(kind)
    res[~(np.isfinite(res) & (res > 0))] = invalid  # overflow to inf / underflow to 0: invalid
    return res


def depth_to_disparity(
    depth: NDArray[np.floating], focal: float, baseline: float, *, dtype: DTypeLike = np.float32,
    invalid: float = 0.0,
) -> NDArray[np.floating]:
    """``d = b·f / z`` for every valid depth; ``invalid`` (default 0) elsewhere.

    Invalid depth (0, negative, NaN, inf) and a depth whose disparity overflows or
    underflows ``dtype`` give ``invalid``, never inf (see the module doc).

    Args:
        depth: any shape, metres.
        focal: focal length in pixels along the baseline (> 0).
        baseline: virtual baseline in metres (> 0).
        dtype: output float dtype; computed in float64 either way.
        invalid: 0 (default) or NaN, written where the depth or the result is invalid.

    Returns:
        Disparity in pixels, same shape, ``invalid`` where the depth was invalid.
    """
    bf = positive_finite(focal, "focal") * positive_finite(baseline, "baseline")
    return _reciprocal_scaled(depth, bf, dtype=dtype, invalid=invalid, name="depth")


def disparity_to_depth(
    disparity: NDArray[np.floating], focal: float, baseline: float, *, dtype: DTypeLike = np.float32,
    invalid: float = 0.0,
) -> NDArray[np.floating]:
    """``z = b·f / d`` for every valid disparity; ``invalid`` (default 0) elsewhere.

    Invalid disparity (0, negative, NaN, inf), a disparity so small that ``b·f / d``
    overflows ``dtype`` (e.g. 1e-40 px) and one so large that it underflows to 0 give
    ``invalid``, never inf (see the module doc).

    Args:
        disparity: any shape, pixels.
        focal: focal length in pixels along the baseline (> 0).
        baseline: virtual baseline in metres (> 0).
        dtype: output float dtype; computed in float64 either way.
        invalid: 0 (default) or NaN, written where the disparity or the result is invalid.

    Returns:
        Depth in metres, same shape, ``invalid`` where the disparity was invalid.
    """
    bf = positive_finite(focal, "focal") * positive_finite(baseline, "baseline")
    return _reciprocal_scaled(disparity, bf, dtype=dtype, invalid=invalid, name="disparity")


def _camera_xyz(points: Any, extrinsics: Extrinsics | None) -> NDArray[np.float64]:
    """``(N, 3)`` camera-frame coordinates of ``(N, >=3)`` sensor points (float64)."""
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    return xyz @ extrinsics.R.T + extrinsics.T if extrinsics is not None else xyz


def _landing(
    xyz: NDArray[np.float64], intrinsics: Intrinsics, shape: tuple[int, int]
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]:
    """``(finite, front, inside, u, v)`` of camera-frame points ``xyz`` ``(N, 3)``: finite rows,
    in front of the camera (z > 0), landing inside the ``(H, W)`` image, and their pixel
    ``u = round(fx X/Z + cx)``, ``v = round(fy Y/Z + cy)`` (meaningful where ``front``)."""
    finite = np.asarray(np.isfinite(xyz).all(axis=1), dtype=bool)
    front = finite & (np.where(finite, xyz[:, 2], 0.0) > 0)
    z = np.where(front, xyz[:, 2], 1.0)
    with np.errstate(invalid="ignore", over="ignore"):
        u = np.floor(intrinsics.fx * np.where(front, xyz[:, 0], 0.0) / z + intrinsics.cx + 0.5)
        v = np.floor(intrinsics.fy * np.where(front, xyz[:, 1], 0.0) / z + intrinsics.cy + 0.5)
    h, w = int(shape[0]), int(shape[1])
    inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    return finite, front, inside, u.astype(np.float64), v.astype(np.float64)


#: :func:`check_extrinsics_direction` calls extrinsics inverted when their inverse lands this many
#: times more points in the image (and at least :data:`INVERTED_MIN_FRACTION` of the points).
INVERTED_RATIO = 4.0
#: The fraction of the points the inverse must land in the image to call the extrinsics inverted.
INVERTED_MIN_FRACTION = 0.05


def check_extrinsics_direction(
    points: Any, intrinsics: Intrinsics, shape: tuple[int, int], extrinsics: Extrinsics | None
) -> None:
    """Raise [`InputError`][vpp4dc.errors.InputError] when ``extrinsics`` look inverted (sensor-from-camera given
    for camera-from-sensor): their inverse lands `INVERTED_RATIO` times more of the
    ``(N, >=3)`` ``points`` (metres) in the ``(H, W)`` image, and at least
    `INVERTED_MIN_FRACTION` of them.

    A forward-looking cloud (a depth camera, LiDAR points cropped to the camera) given the
    inverse lands few or no points in the image, while the right transform lands them all.
    A 360 deg LiDAR sweep lands about as many either way (DDAD: 11.8 % with the right
    transform, 9.5 % with its inverse), so it passes, and an inverted transform of such a
    sweep cannot be told from the numbers alone.
    """
    if extrinsics is None:
        return
    pts = np.asarray(points, dtype=np.float64)
    n = pts.shape[0]
    if n == 0:
        return
    inverse = Extrinsics.from_matrix(np.linalg.inv(extrinsics.matrix))
    given = int(_landing(_camera_xyz(pts, extrinsics), intrinsics, shape)[2].sum())
    flipped = int(_landing(_camera_xyz(pts, inverse), intrinsics, shape)[2].sum())
    if flipped >= INVERTED_RATIO * max(given, 1) and flipped >= INVERTED_MIN_FRACTION * n:
        raise InputError(
            f"extrinsics: they land {given} of {n} points in the image, their inverse {flipped}: they look "
            "inverted (sensor-from-camera instead of camera-from-sensor); pass the inverse matrix "
            "(numpy.linalg.inv), or, if they are right, project with check_extrinsics=False"
        )


def project_points(
    points: NDArray[np.floating],
    intrinsics: Intrinsics,
    shape: tuple[int, int],
    extrinsics: Extrinsics | None = None,
    *,
    unit: str | None = None,
    check_extrinsics: bool = True,
) -> NDArray[np.float32]:
    """Project 3-D sensor points into the camera with ``K [R|T]``, keeping the nearest per pixel.

    Args:
        points: ``(N, 3)`` or ``(N, >=3)`` (extra columns, e.g. intensity, are ignored), in
            ``unit``, in the sensor frame.
        intrinsics: the camera's K.
        shape: ``(H, W)`` of the image.
        extrinsics: camera-from-sensor transform; identity if None.
        unit: ``"m"``, ``"cm"`` or ``"mm"``; None means metres for a float array and is an
            error for an integer one (see [`vpp4dc.geometry.units.points_in_metres`][vpp4dc.geometry.units.points_in_metres]).
        check_extrinsics: refuse extrinsics that look inverted
            ([`check_extrinsics_direction`][vpp4dc.geometry.conversions.check_extrinsics_direction]).

    Returns:
        ``(H, W)`` float32 depth in metres (camera z), 0 where no point lands. Points behind
        the camera (z <= 0), non-finite points and points outside the image are dropped.
        Pixel ``(u, v)`` is ``round(fx X/Z + cx), round(fy Y/Z + cy)``.

    Raises:
        InputError: ``intrinsics`` / ``extrinsics`` of the wrong type (a raw matrix),
            ``points`` is not ``(N, >=3)``, an integer array without ``unit``,
            ``shape`` is not positive, the intrinsics do not fit the image (see
            [`Intrinsics.check_image`][vpp4dc.geometry.camera.Intrinsics.check_image]), or the extrinsics look inverted.
    """
    if not isinstance(intrinsics, Intrinsics):
        raise InputError(f"intrinsics: expected a vpp4dc Intrinsics (e.g. Intrinsics.from_matrix(K)), got "
                         f"{type(intrinsics).__name__}")
    if extrinsics is not None and not isinstance(extrinsics, Extrinsics):
        raise InputError(f"extrinsics: expected None or a vpp4dc Extrinsics (e.g. Extrinsics.from_matrix(T)), got "
                         f"{type(extrinsics).__name__}")
    pts = points_in_metres(points, unit)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise InputError(f"points: expected an (N, 3) array of metres, got shape {np.shape(points)}")
    h, w = int(shape[0]), int(shape[1])
    if h < 1 or w < 1:
        raise InputError(f"shape: must be positive (H, W), got {shape}")
    intrinsics.check_image((h, w))
    if check_extrinsics:
        check_extrinsics_direction(pts, intrinsics, (h, w), extrinsics)
    xyz = _camera_xyz(pts, extrinsics)
    _, _, inside, u, v = _landing(xyz, intrinsics, (h, w))
    depth = np.zeros((h, w), dtype=np.float32)
    if not inside.any():
        return depth
    idx = v[inside].astype(np.int64) * w + u[inside].astype(np.int64)
    zz = xyz[inside, 2].astype(np.float32)
    flat = np.full(h * w, np.inf, dtype=np.float32)
    np.minimum.at(flat, idx, zz)
    flat[~np.isfinite(flat)] = 0.0
    return flat.reshape(h, w)


def describe_projection(
    points: NDArray[np.floating],
    intrinsics: Intrinsics,
    shape: tuple[int, int],
    extrinsics: Extrinsics | None = None,
) -> str:
    """Where [`project_points`][vpp4dc.geometry.conversions.project_points] puts ``points`` (metres): how many are non-finite, behind the
    camera, outside the ``(H, W)`` image and inside it (one line, for error messages)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        return f"points of shape {pts.shape}, expected (N, 3)"
    finite, front, inside_mask, _, _ = _landing(_camera_xyz(pts, extrinsics), intrinsics, shape)
    h, w = int(shape[0]), int(shape[1])
    inside = int(inside_mask.sum())
    n = pts.shape[0]
    behind = int((finite & ~front).sum())
    text = (f"{n} point(s): {n - int(finite.sum())} non-finite, {behind} behind the camera (z <= 0), "
            f"{int(front.sum()) - inside} outside the {w}x{h} image, {inside} inside")
    if extrinsics is not None and inside == 0:
        inverse = Extrinsics.from_matrix(np.linalg.inv(extrinsics.matrix))
        flipped = int(_landing(_camera_xyz(pts, inverse), intrinsics, shape)[2].sum())
        if flipped:
            text += f"; the inverse extrinsics would land {flipped} inside: are they sensor-from-camera?"
    return text


def filter_occluded_points(
    depth: NDArray[np.floating], *, window: int = 7, threshold: float = 1.0
) -> NDArray[np.float32]:
    """Drop LiDAR points seen through foreground objects (the paper's protocol).

    A LiDAR scanner sits apart from the camera, so after projection some far points land
    between nearer ones. A point is dropped when its depth exceeds the minimum valid depth
    in the ``window × window`` neighbourhood centred on it by more than ``threshold``.

    Args:
        depth: ``(H, W)`` sparse depth in metres, 0 = no point.
        window: odd neighbourhood size in pixels (paper: 7).
        threshold: allowed depth excess over the local minimum, metres.

    Returns:
        A filtered copy, float32 ``(H, W)``; ``depth`` is not modified.
    """
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise InputError(f"depth: expected (H, W), got shape {d.shape}")
    if window < 1 or window % 2 == 0:
        raise InputError(f"window: must be a positive odd number of pixels, got {window}")
    if not np.isfinite(threshold) or threshold < 0:
        raise InputError(f"threshold: must be a finite number of metres >= 0, got {threshold}")
    valid = np.isfinite(d) & (d > 0)
    work = np.where(valid, d, np.float32(np.inf)).astype(np.float32)
    kernel = np.ones((window, window), dtype=np.uint8)
    local_min = cv2.erode(work, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=float("inf"))
    keep = valid & (d - local_min <= threshold)
    return np.where(keep, d, np.float32(0.0)).astype(np.float32)
