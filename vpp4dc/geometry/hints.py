"""Sparse hints as a list (cost follows the number of hints, not the image area)."""

from __future__ import annotations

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
        if n and not (np.isfinite(self.disparity).all() and (self.disparity > 0).all()):
            raise InputError("hints: disparities must be finite and > 0")
        if n > 1:
            flat = self.y.astype(np.int64) * w + self.x
            if np.unique(flat).size != n:
                raise InputError("hints: two or more hints share a pixel; keep one hint per pixel")

    def __len__(self) -> int:
        return int(self.y.shape[0])

    @classmethod
    def from_disparity_map(cls, disparity: NDArray[np.floating]) -> Hints:
        """Hints at every pixel of an ``(H, W)`` map with a finite disparity > 0, in raster order."""
        d = np.asarray(disparity)
        if d.ndim != 2:
            raise InputError(f"disparity: expected (H, W), got shape {d.shape}")
        valid = np.isfinite(d) & (d > 0)
        ys, xs = np.nonzero(valid)
        return cls(y=ys, x=xs, disparity=d[ys, xs].astype(np.float64), shape=d.shape)

    def to_map(self, dtype: DTypeLike = np.float32) -> NDArray[Any]:
        """The ``(H, W)`` disparity map, 0 where there is no hint."""
        out: NDArray[Any] = np.zeros(self.shape, dtype=dtype)
        out[self.y, self.x] = self.disparity
        return out
