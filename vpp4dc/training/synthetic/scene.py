"""Analytic 3-D primitives and a z-buffer renderer (numpy + OpenCV, no torch).

Camera frame: x right, y down, z forward (OpenCV), metres. A pixel ``(u, v)`` looks along the
ray ``r = ((u - cx) / fx, (v - cy) / fy, 1)``, so the ray parameter ``t`` of a hit *is* its
depth ``z``. Every primitive intersects a block of rays at once and returns, per pixel, the
depth of its nearest hit in front of the camera (``inf`` = no hit), the surface normal and
2-D surface coordinates in metres (for the texture lookup). [`render`][vpp4dc.training.synthetic.scene.render] keeps, per pixel,
the nearest hit of all primitives (z-buffer: a strictly nearer hit replaces the stored one;
ties keep the earlier primitive) and shades it.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import attrs
import cv2
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError
from vpp4dc.geometry.camera import Intrinsics

__all__ = [
    "Box",
    "Hit",
    "Light",
    "Plane",
    "Primitive",
    "Rectangle",
    "Rendering",
    "Sphere",
    "render",
    "rotation",
]

#: Hits nearer than this (metres) are ignored (the camera is not inside anything).
NEAR = 1e-3

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


def rotation(yaw: float, pitch: float, roll: float) -> F64:
    """The 3×3 rotation ``Rz(roll) @ Rx(pitch) @ Ry(yaw)`` (radians)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return rz @ rx @ ry


def _vec3(value: object) -> F64:
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise InputError(f"expected 3 finite numbers, got {value!r}")
    return a


def _rot(value: object) -> F64:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (3, 3) or not np.isfinite(a).all():
        raise InputError(f"expected a finite 3x3 rotation, got shape {a.shape}")
    if not np.allclose(a @ a.T, np.eye(3), atol=1e-6):
        raise InputError("rotation: the matrix is not orthonormal")
    return a


@attrs.frozen(eq=False)
class Hit:
    """A primitive's hits on a block of rays, all arrays ``(h, w)`` (``normal``: ``(h, w, 3)``).

    Attributes:
        depth: float64 depth in metres, ``inf`` where the ray misses.
        normal: float64 unit normal (any orientation; the renderer faces it to the camera).
        s, t: float64 surface coordinates in metres.
    """

    depth: F64
    normal: F64
    s: F64
    t: F64


@runtime_checkable
class Primitive(Protocol):
    """A surface the renderer can draw."""

    @property
    def texture(self) -> int:
        """Index of the surface's texture in the renderer's list."""
        ...

    def bounds(self) -> NDArray[np.float64] | None:
        """``(N, 3)`` points whose convex hull contains the surface, or None (unbounded)."""
        ...

    def intersect(self, rx: F64, ry: F64) -> Hit:
        """Hits of the rays ``(rx, ry, 1)``; ``rx`` is ``(1, w)`` and ``ry`` ``(h, 1)``."""
        ...


def _plane_hits(rx: F64, ry: F64, point: F64, normal: F64) -> tuple[F64, F64]:
    """Ray parameter (= depth) of the plane through ``point`` with ``normal``; and n·r."""
    ndr = normal[0] * rx + normal[1] * ry + normal[2]
    num = float(normal @ point)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / ndr
    t = np.where((t > NEAR) & np.isfinite(t), t, np.inf)
    return t, ndr


@attrs.frozen(eq=False)
class Plane:
    """An infinite plane through ``point`` with unit ``normal`` (camera frame, metres).

    ``axes`` (2 × 3, orthonormal, in the plane) orient the texture.
    """

    point: F64 = attrs.field(converter=_vec3)
    normal: F64 = attrs.field(converter=_vec3)
    texture: int = 0

    def __attrs_post_init__(self) -> None:
        n = float(np.linalg.norm(self.normal))
        if n < 1e-9:
            raise InputError("Plane: normal must not be zero")
        object.__setattr__(self, "normal", self.normal / n)

    def axes(self) -> tuple[F64, F64]:
        helper = np.array([0.0, 0.0, 1.0]) if abs(self.normal[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = np.cross(self.normal, helper)
        e1 /= np.linalg.norm(e1)
        return e1, np.cross(self.normal, e1)

    def bounds(self) -> None:
        return None

    def intersect(self, rx: F64, ry: F64) -> Hit:
        t, _ = _plane_hits(rx, ry, self.point, self.normal)
        e1, e2 = self.axes()
        tt = np.where(np.isfinite(t), t, 0.0)
        dx, dy, dz = tt * rx - self.point[0], tt * ry - self.point[1], tt - self.point[2]
        s = dx * e1[0] + dy * e1[1] + dz * e1[2]
        u = dx * e2[0] + dy * e2[1] + dz * e2[2]
        normal = np.broadcast_to(self.normal, t.shape + (3,))
        return Hit(t, normal, s, u)


@attrs.frozen(eq=False)
class Rectangle:
    """A planar rectangle: centre, rotation (columns: in-plane axis 1, axis 2, normal) and half sizes."""

    center: F64 = attrs.field(converter=_vec3)
    rotation: F64 = attrs.field(converter=_rot)
    half_size: tuple[float, float] = attrs.field(converter=lambda v: (float(v[0]), float(v[1])))
    texture: int = 0

    def __attrs_post_init__(self) -> None:
        if not (self.half_size[0] > 0 and self.half_size[1] > 0):
            raise InputError(f"Rectangle: half sizes must be > 0, got {self.half_size}")

    def bounds(self) -> F64:
        a, b = self.rotation[:, 0] * self.half_size[0], self.rotation[:, 1] * self.half_size[1]
        return np.stack([self.center + sa * a + sb * b for sa in (-1, 1) for sb in (-1, 1)])

    def intersect(self, rx: F64, ry: F64) -> Hit:
        n = self.rotation[:, 2]
        t, _ = _plane_hits(rx, ry, self.center, n)
        tt = np.where(np.isfinite(t), t, 0.0)
        dx, dy, dz = tt * rx - self.center[0], tt * ry - self.center[1], tt - self.center[2]
        e1, e2 = self.rotation[:, 0], self.rotation[:, 1]
        s = dx * e1[0] + dy * e1[1] + dz * e1[2]
        u = dx * e2[0] + dy * e2[1] + dz * e2[2]
        inside = (np.abs(s) <= self.half_size[0]) & (np.abs(u) <= self.half_size[1])
        t = np.where(inside, t, np.inf)
        return Hit(t, np.broadcast_to(n, t.shape + (3,)), s, u)


@attrs.frozen(eq=False)
class Sphere:
    """A sphere of ``radius`` metres around ``center``."""

    center: F64 = attrs.field(converter=_vec3)
    radius: float = attrs.field(converter=float)
    texture: int = 0

    def __attrs_post_init__(self) -> None:
        if not (self.radius > 0 and np.isfinite(self.radius)):
            raise InputError(f"Sphere: radius must be > 0, got {self.radius!r}")

    def bounds(self) -> F64:
        c, r = self.center, self.radius
        return np.stack([c + r * np.array([sx, sy, sz]) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])

    def intersect(self, rx: F64, ry: F64) -> Hit:
        c = self.center
        a = rx * rx + ry * ry + 1.0
        b = rx * c[0] + ry * c[1] + c[2]  # r·c
        cc = float(c @ c) - self.radius**2
        disc = b * b - a * cc
        root = np.sqrt(np.maximum(disc, 0.0))
        t0 = (b - root) / a
        t1 = (b + root) / a
        t = np.where(t0 > NEAR, t0, np.where(t1 > NEAR, t1, np.inf))
        t = np.where(disc >= 0, t, np.inf)
        tt = np.where(np.isfinite(t), t, 0.0)
        px, py, pz = tt * rx - c[0], tt * ry - c[1], tt - c[2]
        normal = np.stack([px, py, pz], axis=-1) / self.radius
        s = self.radius * np.arctan2(px, pz)
        u = self.radius * np.arcsin(np.clip(py / self.radius, -1.0, 1.0))
        return Hit(t, normal, s, u)


@attrs.frozen(eq=False)
class Box:
    """An oriented box: centre, rotation (box axes as columns) and half extents (metres)."""

    center: F64 = attrs.field(converter=_vec3)
    rotation: F64 = attrs.field(converter=_rot)
    half_size: F64 = attrs.field(converter=_vec3)
    texture: int = 0

    def __attrs_post_init__(self) -> None:
        if not (self.half_size > 0).all():
            raise InputError(f"Box: half sizes must be > 0, got {self.half_size.tolist()}")

    def bounds(self) -> F64:
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        return self.center + (corners * self.half_size) @ self.rotation.T

    def intersect(self, rx: F64, ry: F64) -> Hit:
        r = self.rotation
        o = -(r.T @ self.center)  # camera centre in box coordinates
        shape = np.broadcast_shapes(rx.shape, ry.shape)
        d = [r[0, k] * rx + r[1, k] * ry + r[2, k] for k in range(3)]  # ray direction, box coords
        tnear = np.full(shape, -np.inf)
        tfar = np.full(shape, np.inf)
        axis = np.zeros(shape, dtype=np.int8)
        for k in range(3):
            dk = np.broadcast_to(d[k], shape)
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (-self.half_size[k] - o[k]) / dk
                t2 = (self.half_size[k] - o[k]) / dk
            parallel = dk == 0
            inside = abs(o[k]) <= self.half_size[k]
            lo = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
            hi = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
            axis = np.where(lo > tnear, np.int8(k), axis)
            tnear = np.maximum(tnear, lo)
            tfar = np.minimum(tfar, hi)
        t = np.where((tnear <= tfar) & (tnear > NEAR), tnear, np.inf)
        tt = np.where(np.isfinite(t), t, 0.0)
        local = [o[k] + tt * np.broadcast_to(d[k], shape) for k in range(3)]
        # the normal of the face hit, in camera coordinates; surface coords = the other two axes
        normal = np.empty(shape + (3,))
        s = np.empty(shape)
        u = np.empty(shape)
        for k in range(3):
            sel = axis == k
            normal[sel] = r[:, k]
            a, b = [j for j in range(3) if j != k]
            s[sel] = local[a][sel] + 3.0 * k * self.half_size.max()  # faces get distinct texture areas
            u[sel] = local[b][sel]
        return Hit(t, normal, s, u)


@attrs.frozen
class Light:
    """Lambertian lighting: ``shade = ambient + diffuse · max(0, n · (-direction))``.

    Attributes:
        direction: unit direction the light travels (camera frame).
        ambient: ambient term (0..1).
        diffuse: diffuse term (0..1).
    """

    direction: F64 = attrs.field(converter=_vec3, factory=lambda: np.array([0.3, 0.6, 0.7]))
    ambient: float = 0.35
    diffuse: float = 0.65

    def __attrs_post_init__(self) -> None:
        n = float(np.linalg.norm(self.direction))
        if n < 1e-9:
            raise InputError("Light: direction must not be zero")
        object.__setattr__(self, "direction", self.direction / n)


@attrs.frozen(eq=False)
class Rendering:
    """What [`render`][vpp4dc.training.synthetic.scene.render] returns.

    Attributes:
        image: ``(H, W, 3)`` uint8 RGB.
        depth: ``(H, W)`` float32 depth in metres, 0 where no surface is seen.
        labels: ``(H, W)`` int16 index of the primitive seen at each pixel, -1 for none.
        normals: ``(H, W, 3)`` float32 unit normals facing the camera (0 where no surface).
    """

    image: NDArray[np.uint8]
    depth: F32
    labels: NDArray[np.int16]
    normals: F32


def _bbox(points: F64 | None, k: Intrinsics, h: int, w: int, margin: int = 2) -> tuple[int, int, int, int] | None:
    """Pixel box ``(y0, y1, x0, x1)`` (exclusive ends) holding the projection, or None if off screen."""
    if points is None or (points[:, 2] <= NEAR).any():
        return 0, h, 0, w
    u = k.fx * points[:, 0] / points[:, 2] + k.cx
    v = k.fy * points[:, 1] / points[:, 2] + k.cy
    x0, x1 = int(np.floor(u.min())) - margin, int(np.ceil(u.max())) + margin + 1
    y0, y1 = int(np.floor(v.min())) - margin, int(np.ceil(v.max())) + margin + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x0 >= x1 or y0 >= y1:
        return None
    return y0, y1, x0, x1


def _texture_atlas(textures: list[F32] | tuple[F32, ...]) -> tuple[F32, NDArray[np.int64]]:
    """``(atlas, offsets)``: every texture padded by one wrapped texel, stacked vertically.

    One bilinear remap of the whole image then samples every surface with wrapping; texture
    ``i`` starts at atlas row ``offsets[i]``.
    """
    tiles = [np.pad(np.asarray(t, dtype=np.float32), ((0, 1), (0, 1), (0, 0)), mode="wrap") for t in textures]
    offsets = np.cumsum([0] + [t.shape[0] for t in tiles])
    atlas = np.zeros((int(offsets[-1]), max(t.shape[1] for t in tiles), 3), dtype=np.float32)
    for tile, off in zip(tiles, offsets):
        atlas[off : off + tile.shape[0], : tile.shape[1]] = tile
    return atlas, offsets


def _shade(normals: F32, rays: tuple[F64, F64], light: Light, colour: F32) -> F32:
    """``(H, W, 3)`` float32 ``colour`` lit by ``light``: ambient + diffuse · max(n · l, 0).

    ``normals`` ``(H, W, 3)`` are first turned to face the camera (``n · r < 0``), in place;
    ``rays`` are the ``(1, W)`` and ``(H, 1)`` ray slopes ``x/z`` and ``y/z``.
    """
    rx_full, ry_full = rays
    ndr = normals[:, :, 0] * rx_full.astype(np.float32) + normals[:, :, 1] * ry_full.astype(np.float32)
    ndr += normals[:, :, 2]
    sign = np.where(ndr > 0, np.float32(-1), np.float32(1))
    normals *= sign[:, :, None]
    ld = (-light.direction).astype(np.float32)
    shade = normals @ ld
    np.maximum(shade, 0, out=shade)
    shade *= np.float32(light.diffuse)
    shade += np.float32(light.ambient)
    return colour * shade[:, :, None]


def render(
    primitives: list[Primitive] | tuple[Primitive, ...],
    intrinsics: Intrinsics,
    height: int,
    width: int,
    *,
    textures: list[F32] | tuple[F32, ...] | None = None,
    texture_scale: list[float] | tuple[float, ...] | None = None,
    light: Light | None = None,
    background: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Rendering:
    """Z-buffer render of ``primitives`` seen by a pinhole camera at the origin.

    Args:
        primitives: the surfaces; a pixel shows the nearest hit (ties: the earlier one).
        intrinsics: the camera, pixels.
        height: image height, pixels.
        width: image width, pixels.
        textures: RGB texture images ``(T, T, 3)`` float32 0..255, indexed by each
            primitive's ``texture`` (default: one mid-grey texture).
        texture_scale: texels per metre of surface, per texture (default 64).
        light: the lighting (default [`Light`][vpp4dc.training.synthetic.scene.Light]).
        background: RGB 0..255 where no surface is seen.

    Returns:
        A [`Rendering`][vpp4dc.training.synthetic.scene.Rendering] (depth 0 and label -1 where nothing is hit).
    """
    if height < 1 or width < 1:
        raise InputError(f"render: height and width must be >= 1, got {height}x{width}")
    k = intrinsics
    light = Light() if light is None else light
    if not textures:
        textures = [np.full((8, 8, 3), 128.0, dtype=np.float32)]
        texture_scale = None
    if texture_scale is None:
        texture_scale = [64.0] * len(textures)
    if len(texture_scale) != len(textures):
        raise InputError("render: give one texture_scale per texture")
    atlas, offsets = _texture_atlas(textures)
    rx_full = ((np.arange(width, dtype=np.float64) - k.cx) / k.fx)[None, :]
    ry_full = ((np.arange(height, dtype=np.float64) - k.cy) / k.fy)[:, None]
    zbuf = np.full((height, width), np.inf)
    labels = np.full((height, width), -1, dtype=np.int16)
    normals = np.zeros((height, width, 3), dtype=np.float32)
    map_x = np.zeros((height, width), dtype=np.float32)
    map_y = np.zeros((height, width), dtype=np.float32)
    for idx, prim in enumerate(primitives):
        tid = prim.texture
        if not (0 <= tid < len(textures)):
            raise InputError(f"render: primitive {idx} uses texture {tid}, only {len(textures)} given")
        box = _bbox(prim.bounds(), k, height, width)
        if box is None:
            continue
        y0, y1, x0, x1 = box
        hit = prim.intersect(rx_full[:, x0:x1], ry_full[y0:y1])
        zb = zbuf[y0:y1, x0:x1]
        nearer = hit.depth < zb
        if not nearer.any():
            continue
        np.copyto(zb, hit.depth, where=nearer)
        np.copyto(labels[y0:y1, x0:x1], np.int16(idx), where=nearer)
        np.copyto(normals[y0:y1, x0:x1], hit.normal, where=nearer[:, :, None], casting="unsafe")
        th, tw = textures[tid].shape[:2]
        scale = float(texture_scale[tid])
        np.copyto(map_x[y0:y1, x0:x1], np.mod(hit.s * scale, tw), where=nearer, casting="unsafe")
        np.copyto(map_y[y0:y1, x0:x1], np.mod(hit.t * scale, th) + offsets[tid], where=nearer, casting="unsafe")

    seen = labels >= 0
    if seen.any():
        colour = np.asarray(cv2.remap(atlas, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE),
                            dtype=np.float32)
        image = _shade(normals, (rx_full, ry_full), light, colour)
        image[~seen] = np.asarray(background, dtype=np.float32)
    else:
        image = np.empty((height, width, 3), dtype=np.float32)
        image[:] = np.asarray(background, dtype=np.float32)
    depth = np.where(seen, zbuf, 0.0).astype(np.float32)
    out = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    return Rendering(out, depth, labels, normals)
