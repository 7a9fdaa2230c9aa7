"""Pinhole intrinsics of the reference (RGB) camera and the extrinsics of a depth sensor."""

from __future__ import annotations

from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError
from vpp4dc.geometry.units import check_focal


def _finite(name: str):
    def check(instance: Any, attribute: attrs.Attribute, value: float) -> None:
        if not np.isfinite(value):
            raise InputError(f"{name}: must be finite, got {value!r}")

    return check


def _positive(name: str):
    def check(instance: Any, attribute: attrs.Attribute, value: float) -> None:
        if not np.isfinite(value) or value <= 0:
            raise InputError(f"{name}: focal length must be a finite number > 0 px, got {value!r}")

    return check


@attrs.frozen
class Intrinsics:
    """Pinhole intrinsics in pixels (pixel centres at integer coordinates, OpenCV convention).

    Attributes:
        fx, fy: focal lengths in pixels (> 0).
        cx, cy: principal point in pixels.
    """

    fx: float = attrs.field(converter=float, validator=_positive("fx"))
    fy: float = attrs.field(converter=float, validator=_positive("fy"))
    cx: float = attrs.field(converter=float, validator=_finite("cx"))
    cy: float = attrs.field(converter=float, validator=_finite("cy"))

    @classmethod
    def from_matrix(cls, K: Any) -> Intrinsics:
        """Build from a 3×3 camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (skew must be 0).

        Nine values in row-major order (as KITTI's one-line ``intrinsics.txt``) are accepted too.
        """
        k = np.asarray(K, dtype=np.float64)
        if k.shape == (9,):
            k = k.reshape(3, 3)
        if k.shape != (3, 3):
            raise InputError(f"K: expected a 3x3 matrix, got shape {k.shape}")
        if not np.isfinite(k).all():
            raise InputError("K: contains NaN or inf")
        if abs(k[0, 1]) > 1e-9 or abs(k[1, 0]) > 1e-9 or abs(k[2, 0]) > 1e-9 or abs(k[2, 1]) > 1e-9:
            raise InputError(f"K: skew and off-diagonal terms must be 0, got {k.tolist()}")
        if abs(k[2, 2] - 1.0) > 1e-9:
            raise InputError(f"K: K[2,2] must be 1, got {k[2, 2]:g}")
        return cls(fx=k[0, 0], fy=k[1, 1], cx=k[0, 2], cy=k[1, 2])

    @classmethod
    def from_focal(cls, focal: float, width: int, height: int) -> Intrinsics:
        """Square pixels with focal ``focal`` px and the principal point at the image centre."""
        return cls(fx=focal, fy=focal, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0)

    def check_image(self, shape: tuple[int, ...], name: str = "intrinsics") -> None:
        """Raise [`InputError`][vpp4dc.errors.InputError] unless these intrinsics can belong to an ``(H, W)`` image.

        The principal point must lie inside it: pixel centres are at integer coordinates, so
        ``-0.5 <= cx <= W - 0.5`` and ``-0.5 <= cy <= H - 0.5`` (outside almost always means
        intrinsics of another resolution or crop). The focal lengths must be a pinhole
        camera's ([`vpp4dc.geometry.units.check_focal`][vpp4dc.geometry.units.check_focal]): below 0.05 x the image side
        (a field of view over 174 deg, e.g. ``--focal 4``, millimetres typed as pixels) is an
        error naming the fix, an unusual one a ``RuntimeWarning``.
        """
        h, w = int(shape[0]), int(shape[1])
        if not (-0.5 <= self.cx <= w - 0.5 and -0.5 <= self.cy <= h - 0.5):
            raise InputError(
                f"{name}: principal point (cx, cy) = ({self.cx:g}, {self.cy:g}) px lies outside the {w}x{h} "
                "image; are these the intrinsics of another resolution or crop? (scale them with "
                "Intrinsics.scaled / .cropped)"
            )
        check_focal(self.fx, self.fy, (h, w), name)

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The 3×3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def transposed(self) -> Intrinsics:
        """Intrinsics of the transposed image (x and y swapped)."""
        return Intrinsics(fx=self.fy, fy=self.fx, cx=self.cy, cy=self.cx)

    def cropped(self, left: int = 0, top: int = 0) -> Intrinsics:
        """Intrinsics after removing ``left`` columns and ``top`` rows."""
        return attrs.evolve(self, cx=self.cx - left, cy=self.cy - top)

    def scaled(self, factor: float) -> Intrinsics:
        """Intrinsics after resizing the image by ``factor`` (e.g. 0.5 halves it).

        Uses the pixel-centre convention: ``c' = (c + 0.5) * factor - 0.5``.
        """
        return Intrinsics(
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
        )


def _rotation(instance: Any, attribute: attrs.Attribute, value: NDArray[np.float64]) -> None:
    if value.shape != (3, 3):
        raise InputError(f"R: expected a 3x3 rotation matrix, got shape {value.shape}")
    if not np.isfinite(value).all():
        raise InputError("R: contains NaN or inf")
    if not np.allclose(value @ value.T, np.eye(3), atol=1e-4) or np.linalg.det(value) < 0:
        raise InputError("R: not a rotation matrix (R @ R.T must be I and det(R) = +1)")


def _translation(instance: Any, attribute: attrs.Attribute, value: NDArray[np.float64]) -> None:
    if value.shape != (3,):
        raise InputError(f"T: expected 3 values in metres, got shape {value.shape}")
    if not np.isfinite(value).all():
        raise InputError("T: contains NaN or inf")


def _as_array(value: Any) -> NDArray[np.float64]:
    arr = np.array(value, dtype=np.float64)
    arr.setflags(write=False)
    return arr


@attrs.frozen(eq=False)
class Extrinsics:
    """Rigid transform from a depth sensor's frame to the camera frame: ``X_cam = R @ X_sensor + T``.

    Attributes:
        R: ``(3, 3)`` rotation.
        T: ``(3,)`` translation in metres.
    """

    R: NDArray[np.float64] = attrs.field(converter=_as_array, validator=_rotation)
    T: NDArray[np.float64] = attrs.field(converter=lambda v: _as_array(v).reshape(-1), validator=_translation)

    @classmethod
    def identity(cls) -> Extrinsics:
        """The sensor frame is the camera frame."""
        return cls(R=np.eye(3), T=np.zeros(3))

    @classmethod
    def from_matrix(cls, M: Any) -> Extrinsics:
        """Build from a 4×4 (or 3×4) camera-from-sensor matrix ``[R|T]``."""
        m = np.asarray(M, dtype=np.float64)
        if m.shape not in ((4, 4), (3, 4)):
            raise InputError(f"extrinsics: expected a 4x4 or 3x4 [R|T] matrix, got shape {m.shape}")
        return cls(R=m[:3, :3], T=m[:3, 3])

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The 4×4 homogeneous camera-from-sensor matrix."""
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.T
        return m

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Extrinsics):
            return NotImplemented
        return bool(np.array_equal(self.R, other.R) and np.array_equal(self.T, other.T))

    def __hash__(self) -> int:
        return hash((self.R.tobytes(), self.T.tobytes()))
