"""Sparse hints as a list (cost follows the number of hints, not the image area)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import attrs
import numpy as np
from numpy.typing import DTypeLike, NDArray

from vpp4dc.errors import InputError


def _readonly_int32(value: Any) -> NDArray[np.int32]:
    """A read-only flat int32 copy (or view) of ``value``."""
    arr: NDArray[np.int32] = np.ascontiguousarray(value, dtype=np.int32).reshape(-1)
    arr.setflags(write=False)
    return arr


def _readonly_float64(value: Any) -> NDArray[np.float64]:
    """A read-only flat float64 copy (or view) of ``value``."""
    arr: NDArray[np.float64] = np.ascontiguousarray(value, dtype=np.float64).reshape(-1)
    arr.setflags(write=False)
    return arr


def _shape2(value: Any) -> tuple[int, int]:
    return int(value[0]), int(value[1])


def _positive_pixels(d: NDArray[Any]) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[Any]]:
    """``(ys, xs, values)`` of the pixels > 0 of the ``(H, W)`` map ``d``, in raster order.

    By flat index (``np.nonzero`` of a 2-D mask is 5x slower than of the flat one plus a divmod).
    """
    flat_map = d.ravel()
    flat = np.flatnonzero(flat_map > 0)
    ys, xs = np.divmod(flat, d.shape[1]) if d.shape[1] else (flat, flat)
    return ys, xs, np.take(flat_map, flat)


@attrs.frozen(eq=False)
class Hints:
    """Hints in the canonical (target-to-the-right) orientation.

    Attributes:
        y: ``(N,)`` int32 row of each hint.
        x: ``(N,)`` int32 column of each hint.
        disparity: ``(N,)`` float64 disparity in pixels (> 0, finite).
        shape: ``(H, W)`` of the image the hints live in.
    """

    y: NDArray[np.int32] = attrs.field(converter=_readonly_int32)
    x: NDArray[np.int32] = attrs.field(converter=_readonly_int32)
    disparity: NDArray[np.float64] = attrs.field(converter=_readonly_float64)
    shape: tuple[int, int] = attrs.field(converter=_shape2)

    def __attrs_post_init__(self) -> None:
        n = self.y.shape[0]
        if self.x.shape[0] != n or self.disparity.shape[0] != n:
            raise InputError(
                f"hints: y, x and disparity must have the same length, got "
                f"{n}, {self.x.shape[0]}, {self.disparity.shape[0]}"
            )
        h, w = self.shape
        if n and (self.y.min() < 0 or self.y.max() >= h or self.x.min() < 0 or self.x.max() >= w):
            raise InputError(f"hints: coordinates fall outside the image of shape {self.shape}")
        # min > 0 is False when any value is NaN (min propagates NaN); max < inf rules out +inf
        if n and not (self.disparity.min() > 0 and self.disparity.max() < np.inf):
            raise InputError("hints: disparities must be finite and > 0")
        if n > 1:
            flat = self.y.astype(np.int64) * w + self.x
            # hints in raster order (every constructor below makes them so) are distinct: O(N)
            if not (flat[1:] > flat[:-1]).all() and np.unique(flat).size != n:
                raise InputError("hints: two or more hints share a pixel; keep one hint per pixel")

    def __len__(self) -> int:
        return int(self.y.shape[0])


    @classmethod
    def from_disparity_map(cls, disparity: NDArray[np.floating]) -> Hints:
        """Hints at every pixel of an ``(H, W)`` map with a finite disparity > 0, in raster order."""
        d = np.asarray(disparity)
        if d.ndim != 2:
            raise InputError(f"disparity: expected (H, W), got shape {d.shape}")
        ys, xs, values = _positive_pixels(d)  # NaN > 0 is False
        values = values.astype(np.float64)
        keep = values < np.inf
        if not keep.all():
            ys, xs, values = ys[keep], xs[keep], values[keep]
        return cls(y=ys, x=xs, disparity=values, shape=d.shape)

    @classmethod
    def from_depth_map(cls, depth: NDArray[np.floating], depth_to_disparity: Callable[[NDArray[np.float64]], Any]) -> Hints:
        """Hints at every pixel of an ``(H, W)`` depth map (metres) with a depth > 0, in raster order.

        Only the ``N`` depths > 0 are converted, so the cost follows the hints, not the area;
        a depth whose disparity is not finite and > 0 (``depth_to_disparity`` gives 0 or NaN
        there, e.g. an infinite depth) is no hint.

        Args:
            depth: ``(H, W)`` depth in metres, 0 (or NaN) where there is no hint.
            depth_to_disparity: maps an ``(N,)`` float64 array of depths (m) to ``(N,)``
                disparities (px), e.g. ``lambda z: rig.depth_to_disparity(z, dtype=np.float64)``.

        Returns:
            The hints, ``shape`` = ``depth.shape``.

        Raises:
            InputError: ``depth`` is not 2-D, or the converter returns the wrong shape.
        """
        d = np.asarray(depth)
        if d.ndim != 2:
            raise InputError(f"depth: expected (H, W), got shape {d.shape}")
        ys, xs, z = _positive_pixels(d)
        values = np.asarray(depth_to_disparity(z.astype(np.float64)), dtype=np.float64)
        if values.shape != ys.shape:
            raise InputError(f"depth_to_disparity: returned shape {values.shape} for {ys.shape} depths")
        keep = (values > 0) & (values < np.inf)
        if not keep.all():
            ys, xs, values = ys[keep], xs[keep], values[keep]
        return cls(y=ys, x=xs, disparity=values, shape=d.shape)

    def to_map(self, dtype: DTypeLike = np.float32) -> NDArray[Any]:
        """The ``(H, W)`` disparity map, 0 where there is no hint."""
        out: NDArray[Any] = np.zeros(self.shape, dtype=dtype)
        out[self.y, self.x] = self.disparity
        return out
