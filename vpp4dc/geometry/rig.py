"""The virtual stereo rig: reference camera = the RGB camera, target camera at baseline ``b``.

The projector and every matcher work in one *canonical* orientation: the target camera is
to the right of the reference, so a point at column ``x`` with disparity ``d`` appears at
``x - d`` in the target. Other rig directions are realised by flipping and/or transposing
the problem into that orientation and back:

| direction | where the point appears | canonical transform |
|---|---|---|
| ``right`` | ``(x - d, y)`` | identity (the paper's rig) |
| ``left`` | ``(x + d, y)`` | flip columns |
| ``below`` | ``(x, y - d)`` | transpose |
| ``above`` | ``(x, y + d)`` | transpose, then flip columns |

For vertical rigs the focal length along the baseline is ``fy``.
"""

from __future__ import annotations

from typing import Literal

import attrs
import numpy as np
from numpy.typing import DTypeLike, NDArray

from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.geometry.conversions import depth_to_disparity, disparity_to_depth
from vpp4dc.errors import InputError

Direction = Literal["right", "left", "below", "above"]
DIRECTIONS: tuple[str, ...] = ("right", "left", "below", "above")


def _to_metres(value: object) -> float:
    """The baseline as a float; a string, bool, None or other non-number is an [`InputError`][vpp4dc.errors.InputError]
    (``"0.5"`` would be a unit-less guess, so strings are refused rather than parsed)."""
    if isinstance(value, (str, bytes, bool, np.bool_)) or value is None:
        raise InputError(f"baseline: expected a number of metres, got {type(value).__name__} {value!r}")
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"baseline: expected a number of metres, got {type(value).__name__} {value!r}") from None


def _check_intrinsics(instance: object, attribute: attrs.Attribute, value: object) -> None:
    if not isinstance(value, Intrinsics):
        raise InputError(f"intrinsics: expected a vpp4dc Intrinsics (e.g. Intrinsics.from_matrix(K)), got "
                         f"{type(value).__name__} {value!r:.60}")


def _check_baseline(instance: object, attribute: attrs.Attribute, value: float) -> None:
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"baseline: must be a finite number of metres > 0, got {value!r}")


def _check_direction(instance: object, attribute: attrs.Attribute, value: str) -> None:
    if value not in DIRECTIONS:
        raise InputError(f"direction: must be one of {', '.join(DIRECTIONS)}; got {value!r}")


@attrs.frozen
class VirtualRig:
    """A fictitious stereo pair built around the real camera.

    Attributes:
        intrinsics: the reference (RGB) camera.
        baseline: virtual baseline ``b`` in metres (paper: KITTI 0.54, DDAD 0.30, NYU 0.15, VOID 0.10).
        direction: where the target camera sits relative to the reference (see module doc).
    """

    intrinsics: Intrinsics = attrs.field(validator=_check_intrinsics)
    baseline: float = attrs.field(converter=_to_metres, validator=_check_baseline)
    direction: Direction = attrs.field(default="right", validator=_check_direction)

    @property
    def vertical(self) -> bool:
        """True when the baseline is vertical (``below`` / ``above``)."""
        return self.direction in ("below", "above")

    @property
    def focal(self) -> float:
        """Focal length in pixels along the baseline: ``fx`` for horizontal rigs, ``fy`` for vertical."""
        return self.intrinsics.fy if self.vertical else self.intrinsics.fx

    @property
    def bf(self) -> float:
        """``baseline * focal`` in metre-pixels: ``d = bf / z``."""
        return self.baseline * self.focal

    def depth_to_disparity(
        self, depth: NDArray[np.floating], *, dtype: DTypeLike = np.float32, invalid: float = 0.0
    ) -> NDArray[np.floating]:
        """``d = b·f / z`` of this rig for a depth map of any shape (metres -> pixels).

        Delegates to [`vpp4dc.geometry.conversions.depth_to_disparity`][vpp4dc.geometry.conversions.depth_to_disparity] with
        [`focal`][vpp4dc.geometry.rig.VirtualRig.focal] and `baseline`: invalid depth (0, negative, NaN, inf) and a
        disparity that would overflow or underflow ``dtype`` give ``invalid`` (0 or NaN),
        never inf.

        ```pycon
        >>> rig = VirtualRig(Intrinsics(fx=700.0, fy=700.0, cx=10.0, cy=5.0), baseline=0.5)
        >>> rig.depth_to_disparity(np.array([2.0, 0.0])).tolist()
        [175.0, 0.0]

        ```
        """
        return depth_to_disparity(depth, self.focal, self.baseline, dtype=dtype, invalid=invalid)

    def disparity_to_depth(
        self, disparity: NDArray[np.floating], *, dtype: DTypeLike = np.float32, invalid: float = 0.0
    ) -> NDArray[np.floating]:
        """``z = b·f / d`` of this rig for a disparity map of any shape (pixels -> metres).

        Delegates to [`vpp4dc.geometry.conversions.disparity_to_depth`][vpp4dc.geometry.conversions.disparity_to_depth]: invalid
        disparity (0, negative, NaN, inf), one so small that the depth overflows ``dtype``
        (e.g. 1e-40 px) and one so large that it underflows to 0 give ``invalid`` (0 or
        NaN), never inf.

        ```pycon
        >>> rig = VirtualRig(Intrinsics(fx=700.0, fy=700.0, cx=10.0, cy=5.0), baseline=0.5)
        >>> rig.disparity_to_depth(np.array([175.0, 1e-40]), invalid=np.nan).tolist()
        [2.0, nan]

        ```
        """
        return disparity_to_depth(disparity, self.focal, self.baseline, dtype=dtype, invalid=invalid)

    def to_canonical(self, array: NDArray) -> NDArray:
        """Re-orient an ``(H, W, ...)`` array so the target camera is to the right.

        Returns a view when possible; never modifies ``array``. The result has shape
        ``(W, H, ...)`` for vertical rigs.
        """
        a = np.asarray(array)
        if self.vertical:
            a = np.swapaxes(a, 0, 1)
        if self.direction in ("left", "above"):
            a = a[:, ::-1]
        return a

    def from_canonical(self, array: NDArray) -> NDArray:
        """Inverse of [`to_canonical`][vpp4dc.geometry.rig.VirtualRig.to_canonical]."""
        a = np.asarray(array)
        if self.direction in ("left", "above"):
            a = a[:, ::-1]
        if self.vertical:
            a = np.swapaxes(a, 0, 1)
        return a

    def canonical_shape(self, shape: tuple[int, int]) -> tuple[int, int]:
        """``(H, W)`` of the canonical problem for an image of ``shape``."""
        h, w = int(shape[0]), int(shape[1])
        return (w, h) if self.vertical else (h, w)
