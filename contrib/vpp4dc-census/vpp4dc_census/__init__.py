"""A census-transform, winner-takes-all stereo matcher for vpp4dc, registered as ``"census"``.

A third-party plugin: the ``vpp4dc-census`` distribution lists this module under the
``vpp4dc`` entry-point group and implements the ``register_matchers`` hook.

Algorithm (numpy + OpenCV, vectorised over pixels, one loop step per disparity):

1. grey image (mean of the channels), census transform over a ``window x window``
   neighbourhood (bit set where the neighbour is darker than the centre; up to 48 bits in a
   ``uint64`` for a 7x7 window), edges replicated;
2. for every disparity ``d`` in ``0..max_disparity``: Hamming distance between the left
   code at ``x`` and the right code at ``x - d`` (only where ``x - d >= 0``), box-filtered
   over ``aggregate x aggregate`` pixels;
3. winner-takes-all, optional parabola sub-pixel fit on the neighbouring costs, optional
   left-right consistency check (right disparities from the same costs).

The output is NaN where no disparity with ``x - d >= 0`` exists or the left-right check fails.
"""

from __future__ import annotations


import cv2
import numpy as np
from numpy.typing import NDArray

import vpp4dc
from vpp4dc.matching.matcher import MatcherInfo
from vpp4dc.validation import integer_option

__all__ = ["CensusMatcher", "census_transform", "register_matchers"]
__version__ = "0.1.0"


_int = integer_option


def _grey(image: NDArray) -> NDArray[np.float32]:
    arr = np.asarray(image, dtype=np.float32)
    if arr.ndim == 3:
        arr = arr.mean(axis=2, dtype=np.float32)
    if arr.ndim != 2:
        raise ValueError(f"expected an (H, W, C) or (H, W) image, got shape {np.shape(image)}")
    return np.ascontiguousarray(arr)


def census_transform(grey: NDArray[np.float32], window: int) -> NDArray[np.uint64]:
    """Census codes of a grey ``(H, W)`` image over an odd ``window`` (3..7), edges replicated."""
    r = window // 2
    h, w = grey.shape
    padded = cv2.copyMakeBorder(grey, r, r, r, r, cv2.BORDER_REPLICATE)
    code = np.zeros((h, w), dtype=np.uint64)
    bit = 0
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dy == 0 and dx == 0:
                continue
            neighbour = padded[r + dy : r + dy + h, r + dx : r + dx + w]
            code |= (neighbour < grey).astype(np.uint64) << np.uint64(bit)
            bit += 1
    return code


class CensusMatcher:
    """Census transform + Hamming cost + box aggregation, winner-takes-all (numpy/OpenCV)."""

    def __init__(
        self,
        *,
        max_disparity: int = 64,
        window: int = 5,
        aggregate: int = 5,
        subpixel: bool = True,
        lr_check: float | None = 1.0,
    ) -> None:
        self.max_disparity = _int("max_disparity", max_disparity)
        if self.max_disparity < 1:
            raise ValueError(f"max_disparity: must be >= 1, got {max_disparity}")
        self.window = _int("window", window)
        if self.window % 2 == 0 or not 3 <= self.window <= 7:
            raise ValueError(f"window: must be odd, 3..7 (codes fit 64 bits), got {window}")
        self.aggregate = _int("aggregate", aggregate)
        if self.aggregate % 2 == 0 or self.aggregate < 1:
            raise ValueError(f"aggregate: must be odd and >= 1 (1 = no aggregation), got {aggregate}")
        self.subpixel = bool(subpixel)
        if lr_check is not None:
            lr_check = float(lr_check)
            if not np.isfinite(lr_check) or lr_check < 0:
                raise ValueError(f"lr_check: must be a finite number >= 0 or None, got {lr_check}")
        self.lr_check = lr_check
        self.info = MatcherInfo(
            name="census",
            description=f"census {self.window}x{self.window} WTA, box {self.aggregate}",
            max_disparity=float(self.max_disparity),
            divisor=1,
            uses_context=False,
        )

    def __repr__(self) -> str:
        return (
            f"CensusMatcher(max_disparity={self.max_disparity}, window={self.window}, "
            f"aggregate={self.aggregate}, subpixel={self.subpixel}, lr_check={self.lr_check})"
        )

    def _aggregate(self, cost: NDArray[np.float32]) -> NDArray[np.float32]:
        if self.aggregate == 1:
            return cost
        k = self.aggregate
        out = cv2.boxFilter(cost, cv2.CV_32F, (k, k), normalize=True, borderType=cv2.BORDER_REPLICATE)
        return np.asarray(out, dtype=np.float32)

    def compute(
        self, left: NDArray[np.float32], right: NDArray[np.float32], *, context: NDArray | None = None,
        hints: NDArray | None = None,
    ) -> NDArray[np.float32]:
        """Left-referenced float32 ``(H, W)`` disparity, NaN where there is no estimate.

        ``context`` and ``hints`` are ignored (``info.uses_context`` and ``info.uses_hints`` are
        False). Inputs are not modified.
        """
        gl, gr = _grey(left), _grey(right)
        if gl.shape != gr.shape:
            raise ValueError(f"left and right differ in size: {gl.shape} vs {gr.shape}")
        h, w = gl.shape
        cl, cr = census_transform(gl, self.window), census_transform(gr, self.window)
        inf = np.float32(np.inf)
        dmax = min(self.max_disparity, w - 1)

        best = np.full((h, w), inf, dtype=np.float32)
        best_d = np.zeros((h, w), dtype=np.int32)
        c_minus = np.full((h, w), inf, dtype=np.float32)  # cost at best_d - 1
        c_plus = np.full((h, w), inf, dtype=np.float32)  # cost at best_d + 1
        prev = np.full((h, w), inf, dtype=np.float32)  # cost at d - 1
        best_r = np.full((h, w), inf, dtype=np.float32)  # right-referenced WTA
        best_rd = np.zeros((h, w), dtype=np.int32)
        cost = np.empty((h, w), dtype=np.float32)
        for d in range(dmax + 1):
            ham = np.bitwise_count(cl[:, d:] ^ cr[:, : w - d]).astype(np.float32)
            cost[:, :d] = inf
            cost[:, d:] = self._aggregate(np.ascontiguousarray(ham))
            # the step right after the best: its cost is c(best_d + 1)
            np.copyto(c_plus, cost, where=best_d == d - 1)
            better = cost < best
            np.copyto(best, cost, where=better)
            np.copyto(best_d, np.int32(d), where=better)
            np.copyto(c_minus, prev, where=better)
            c_plus[better] = inf
            # right view: pixel xr matches left pixel xr + d
            cr_d = cost[:, d:]
            rb = best_r[:, : w - d]
            rbetter = cr_d < rb
            np.copyto(rb, cr_d, where=rbetter)
            np.copyto(best_rd[:, : w - d], np.int32(d), where=rbetter)
            prev, cost = cost, prev

        valid = np.isfinite(best)
        disp = best_d.astype(np.float32)
        if self.subpixel:
            fit = np.isfinite(c_minus) & np.isfinite(c_plus) & valid
            denom = c_minus - 2.0 * best + c_plus
            with np.errstate(invalid="ignore", divide="ignore"):
                off = np.where(fit & (denom > 0), (c_minus - c_plus) / (2.0 * denom), 0.0)
            disp += np.clip(off, -0.5, 0.5).astype(np.float32)
        if self.lr_check is not None:
            xs = np.arange(w, dtype=np.int32)[None, :]
            xr = np.clip(xs - best_d, 0, w - 1)
            dr = np.take_along_axis(best_rd, xr, axis=1)
            valid &= np.abs(dr - best_d) <= self.lr_check
        disp = np.clip(disp, 0.0, float(self.max_disparity))
        disp[~valid] = np.nan
        return disp.astype(np.float32, copy=False)


@vpp4dc.hookimpl
def register_matchers(register):
    """Register :class:`CensusMatcher` as ``"census"``."""
    register("census", CensusMatcher)
