"""IP-Basic (Ku, Harakeh, Waslander, CRV 2018): fast classical depth completion on the CPU.

"In Defense of Classical Image Processing: Fast Depth Completion on the CPU". Implemented
from the paper's description of its pipeline, on the depth map alone:

1. **Depth inversion** ``d' = max_depth - d`` for valid pixels, so that dilation (a max
   filter) favours *nearer* points and empty pixels (0) stay the smallest value.
2. **Custom-kernel dilation** with a 5×5 diamond (the paper's best kernel).
3. **Small hole closure**: morphological closing with a full 5×5 kernel.
4. **Small hole fill**: empty pixels take a 7×7 dilation.
5. **Extension to the top of the frame** (optional): every column above its top-most valid
   pixel takes that pixel's value, for sensors whose scan stops below the image top.
6. **Large hole fill**: empty pixels take a 31×31 dilation.
7. **Median blur** 5×5, then a **bilateral** (5, σ 1.5, 2.0) or **Gaussian** 5×5 blur
   (Gaussian applied to valid pixels only).
8. **Inversion back** to depth.

This is the paper's "SCPU" baseline of VPP4DC. Pixels still empty at the end stay 0.
"""

from __future__ import annotations

from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError

DIAMOND_KERNEL_5 = np.array(
    [
        [0, 0, 1, 0, 0],
        [0, 1, 1, 1, 0],
        [1, 1, 1, 1, 1],
        [0, 1, 1, 1, 0],
        [0, 0, 1, 0, 0],
    ],
    dtype=np.uint8,
)

_EMPTY = 0.1  # values below this (after inversion) count as empty, as in the paper's code


def _full(n: int) -> NDArray[np.uint8]:
    return np.ones((n, n), dtype=np.uint8)


def ip_basic(
    sparse_depth: Any,
    *,
    max_depth: float = 100.0,
    extrapolate: bool = True,
    blur: Literal["bilateral", "gaussian", "none"] = "bilateral",
) -> NDArray[np.float32]:
    """Dense depth from an ``(H, W)`` sparse depth map with IP-Basic.

    Args:
        sparse_depth: ``(H, W)`` float depth in metres; 0 / NaN = no measurement.
        max_depth: inversion constant in metres; depths above it are clipped to it (KITTI: 100).
        extrapolate: extend the top-most value of each column to the image top and fill
            large holes with a 31×31 dilation (steps 5-6).
        blur: the final smoothing.

    Returns:
        ``(H, W)`` float32 depth in metres, 0 where nothing could be filled.
    """
    d = np.asarray(sparse_depth, dtype=np.float32)
    if d.ndim != 2:
        raise InputError(f"sparse_depth: expected (H, W), got shape {d.shape}")
    if not np.isfinite(max_depth) or max_depth <= 0:
        raise InputError(f"max_depth: must be a finite number of metres > 0, got {max_depth!r}")
    if blur not in ("bilateral", "gaussian", "none"):
        raise InputError(f"blur: must be 'bilateral', 'gaussian' or 'none', got {blur!r}")
    work = np.where(np.isfinite(d) & (d > _EMPTY), np.minimum(d, max_depth), 0).astype(np.float32)
    valid = work > _EMPTY
    work[valid] = max_depth - work[valid] + _EMPTY  # +0.1 keeps the farthest points non-empty

    work = np.asarray(cv2.dilate(work, DIAMOND_KERNEL_5), dtype=np.float32)
    work = np.asarray(cv2.morphologyEx(work, cv2.MORPH_CLOSE, _full(5)), dtype=np.float32)
    empty = work < _EMPTY
    dilated = cv2.dilate(work, _full(7))
    work[empty] = dilated[empty]
    if extrapolate:
        h, w = work.shape
        has = work > _EMPTY
        top = np.where(has.any(axis=0), np.argmax(has, axis=0), h)
        cols = np.flatnonzero(top < h)
        rows = np.arange(h)[:, None]
        above = rows < top[None, :]
        values = np.zeros(w, dtype=np.float32)
        values[cols] = work[top[cols], cols]
        work = np.where(above & (top < h)[None, :], values[None, :], work)
        empty = work < _EMPTY
        dilated = cv2.dilate(work, _full(31))
        work[empty] = dilated[empty]
    work = np.asarray(cv2.medianBlur(work, 5), dtype=np.float32)
    if blur == "bilateral":
        work = np.asarray(cv2.bilateralFilter(work, 5, 1.5, 2.0), dtype=np.float32)
    elif blur == "gaussian":
        has = work > _EMPTY
        blurred = cv2.GaussianBlur(work, (5, 5), 0)
        work[has] = blurred[has]
    has = work > _EMPTY
    out = np.zeros_like(work)
    out[has] = max_depth + _EMPTY - work[has]
    return out
