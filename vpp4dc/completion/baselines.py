"""Classical, learning-free densification baselines for sparse maps (depth, disparity, ...).

* [`nearest_interpolation`][vpp4dc.completion.baselines.nearest_interpolation]: every pixel takes the value of the nearest valid pixel
  (exact Euclidean distance; ties go to the valid pixel first in row-major order).
* [`linear_interpolation`][vpp4dc.completion.baselines.linear_interpolation]: piecewise-linear interpolation over the Delaunay triangulation
  of the valid pixels; outside their convex hull, nearest interpolation.
* Named [`Baseline`][vpp4dc.completion.baselines.Baseline] objects (``nearest``, ``linear``, ``ip_basic``) registered like
  matchers (``vpp4dc.matching.registry.create_baseline``), so evaluations can name them.

Both use OpenCV only (no SciPy). A sparse map is a float ``(H, W)`` array in which 0 and NaN
mark empty pixels, unless an explicit ``valid`` mask says otherwise.
"""

from __future__ import annotations

from typing import Any, Protocol, cast, runtime_checkable

import attrs
import cv2
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError

try:  # the exact O(pixels) transform (vpp4dc/completion/_nearest.c), built at install time with a C compiler
    from vpp4dc.completion import _nearest
except ImportError:  # pragma: no cover - no compiler at install time: the numpy version below
    _nearest = None  # type: ignore[assignment]

__all__ = [
    "Baseline",
    "IPBasicBaseline",
    "LinearBaseline",
    "NearestBaseline",
    "linear_interpolation",
    "nearest_interpolation",
    "nearest_valid_pixel",
]

# Largest number of (triangle, pixel) candidate pairs tested at once by linear_interpolation.
_CHUNK = 1 << 20
_SUPER_MARGIN = 100


def _sparse_and_valid(
    sparse: Any, valid: Any, name: str = "sparse"
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    s = np.asarray(sparse)
    if s.ndim == 3 and s.shape[2] == 1:
        s = s[:, :, 0]
    if s.ndim != 2:
        raise InputError(f"{name}: expected a 2-D (H, W) map, got shape {np.shape(sparse)}")
    if s.size == 0:
        raise InputError(f"{name}: map is empty, shape {s.shape}")
    if s.dtype == np.bool_ or s.dtype.kind not in "fiu":
        raise InputError(f"{name}: dtype {s.dtype} is not numeric")
    s = s.astype(np.float32, copy=False)
    finite = np.isfinite(s)
    if valid is None:
        v = finite & (s != 0)
    else:
        v = np.asarray(valid)
        if v.ndim == 3 and v.shape[2] == 1:
            v = v[:, :, 0]
        if v.dtype != np.bool_:
            raise InputError(f"valid: expected a boolean mask, got dtype {v.dtype}")
        if v.shape != s.shape:
            raise InputError(
                f"valid has shape {v.shape} but {name} has shape {s.shape}; they must match"
            )
        bad = int((v & ~finite).sum())
        if bad:
            raise InputError(f"valid: marks {bad} pixel(s) where {name} is NaN or inf")
    if not v.any():
        raise InputError(
            f"{name}: no valid pixel to interpolate from (all {s.size} pixel(s) are 0, NaN, "
            "inf or outside `valid`)"
        )
    return s, v


def nearest_valid_pixel(valid: NDArray[np.bool_], *, native: bool | None = None) -> NDArray[np.int64]:
    """For every pixel, the row-major flat index ``r * W + c`` of its nearest valid pixel.

    Exact Euclidean distance; ties go to the valid pixel first in row-major order. The compiled
    transform (two O(H·W) passes, ``vpp4dc/completion/_nearest.c``) is used when it was built,
    else the numpy version (same result, slower: ~10x at KITTI size).

    Args:
        valid: ``(H, W)`` boolean mask with at least one True pixel.
        native: force the compiled (True) or the numpy (False) version; None = compiled if built.

    Returns:
        ``(H, W)`` int64 flat indices into ``valid``.

    Raises:
        InputError: ``native=True`` but the compiled transform is not built.
    """
    v = np.ascontiguousarray(valid, dtype=np.bool_)
    if native is None:
        native = _nearest is not None
    if native:
        if _nearest is None:
            raise InputError("native=True: vpp4dc.completion._nearest was not built here (no C compiler at install)")
        out = np.empty(v.shape, np.int64)
        _nearest.nearest(v.view(np.uint8), out, v.shape[0], v.shape[1])
        return out
    return np.flatnonzero(v)[_nearest_index(v)]


def _nearest_index(valid: NDArray[np.bool_]) -> NDArray[np.int64]:
    """For every pixel, the row-major rank (0-based) of its nearest valid pixel (exact L2).

    ``cv2.distanceTransformWithLabels`` with one label per valid pixel gives an approximate
    answer (its distance masks are not exactly Euclidean). It is then corrected by
    propagation: each pixel adopts a neighbour's label if that label's pixel is strictly
    closer in exact squared distance (ties: the smaller rank), until nothing changes.
    """
    h, w = valid.shape
    src = np.where(valid, 0, 1).astype(np.uint8)
    _, labels = cv2.distanceTransformWithLabels(
        src, cv2.DIST_L2, cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL
    )
    # DIST_LABEL_PIXEL numbers the zero pixels 1, 2, ... in row-major order.
    if int(valid.sum()) == 1:
        return np.zeros((h, w), np.int64)
    it = np.int32 if max(h, w) < 30000 else np.int64  # squared distances must not overflow
    ys, xs = (a.astype(it) for a in np.nonzero(valid))
    idx = cast("NDArray[np.signedinteger]", labels.astype(it) - 1)
    yy, xx = (a.astype(it) for a in np.mgrid[0:h, 0:w])
    best = (yy - ys[idx]) ** 2 + (xx - xs[idx]) ** 2
    pw = w + 2  # row stride of the padded label image
    offsets = [dy * pw + dx for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
    # A pixel whose 3x3 neighbourhood holds a single label cannot change in the first round.
    kernel = np.ones((3, 3), np.uint8)
    lab = idx.astype(np.float64)
    active = cv2.dilate(lab, kernel) != cv2.erode(lab, kernel)
    idx_flat, best_flat = idx.ravel(), best.ravel()
    while active.any():
        padded = np.pad(idx, 1, mode="edge").ravel()
        flat = np.flatnonzero(active)
        ay, ax = (a.astype(it) for a in np.divmod(flat, w))
        centre = (ay + 1) * pw + (ax + 1)
        cur = idx_flat[flat]
        cur_d = best_flat[flat]
        for off in offsets:
            cand = padded[centre + off]
            d = (ay - ys[cand]) ** 2 + (ax - xs[cand]) ** 2
            upd = (d < cur_d) | ((d == cur_d) & (cand < cur))
            cur = np.where(upd, cand, cur)
            cur_d = np.where(upd, d, cur_d)
        moved = cur != idx_flat[flat]
        if not moved.any():
            break
        idx_flat[flat] = cur
        best_flat[flat] = cur_d
        changed = np.zeros(h * w, np.uint8)
        changed[flat[moved]] = 1
        # Only pixels next to a change can improve in the next round.
        active = cv2.dilate(changed.reshape(h, w), kernel).astype(bool)
    return idx.astype(np.int64, copy=False)


def nearest_interpolation(
    sparse: NDArray[np.floating], *, valid: NDArray[np.bool_] | None = None
) -> NDArray[np.float32]:
    """Fill every pixel with the value of the nearest valid pixel (Euclidean distance).

    Deterministic: when several valid pixels are equally near, the one first in row-major
    order wins. Valid pixels keep their own value exactly.

    Args:
        sparse: ``(H, W)`` map (float; any units). Empty pixels are 0 or NaN.
        valid: optional boolean ``(H, W)`` mask of the pixels to interpolate from, replacing
            the default ``finite and != 0`` (use it when 0 is a legitimate value). It must not
            mark NaN/inf pixels.

    Returns:
        ``(H, W)`` float32 dense map, in the units of ``sparse``.

    Raises:
        InputError: bad shape or dtype, or no valid pixel at all.
    """
    s, v = _sparse_and_valid(sparse, valid)
    return s.ravel()[nearest_valid_pixel(v)].astype(np.float32, copy=False)


def _delaunay_triangles(
    xs: NDArray[np.int64], ys: NDArray[np.int64], h: int, w: int
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Delaunay triangles of integer points: ``(T, 3)`` x and y corners, ``(T,)`` twice-areas.

    Corners are ordered so that every twice-area (edge-function cross product) is > 0.
    """
    # Subdiv2D starts from a triangle of virtual vertices around ``rect``; the further away they
    # are, the closer the result is to the true Delaunay triangulation near the convex hull
    # (close virtual vertices would steal some hull edges and leave holes inside the hull).
    margin = _SUPER_MARGIN * max(h, w)
    subdiv = cv2.Subdiv2D((-margin, -margin, w + 2 * margin, h + 2 * margin))
    points: Any = np.stack([xs, ys], axis=1).astype(np.float32)  # OpenCV's stubs want a sequence
    subdiv.insert(points)
    tri = np.asarray(subdiv.getTriangleList(), dtype=np.float64).reshape(-1, 3, 2)
    # Drop the triangles that use Subdiv2D's virtual outer vertices.
    inside = ((tri[..., 0] >= 0) & (tri[..., 0] <= w - 1) & (tri[..., 1] >= 0)
              & (tri[..., 1] <= h - 1)).all(axis=1)
    tri = np.rint(tri[inside]).astype(np.int64)
    tx, ty = tri[..., 0], tri[..., 1]
    # Give every triangle a positive signed area (consistent orientation); drop degenerate ones.
    area = (tx[:, 1] - tx[:, 0]) * (ty[:, 2] - ty[:, 0]) - (tx[:, 2] - tx[:, 0]) * (
        ty[:, 1] - ty[:, 0]
    )
    flip = area < 0
    for a in (tx, ty):
        a[flip, 1], a[flip, 2] = a[flip, 2].copy(), a[flip, 1].copy()
    keep = area != 0
    return tx[keep], ty[keep], np.abs(area[keep])


def _interpolate_on_segment(
    out: NDArray[np.float64], xs: NDArray[np.int64], ys: NDArray[np.int64], zs: NDArray[Any]
) -> None:
    """If the points are collinear, write 1-D linear interpolation on the pixels of their
    segment into ``out`` (in place); otherwise leave ``out`` alone."""
    x0, y0 = xs[0], ys[0]
    far = int(np.argmax((xs - x0) ** 2 + (ys - y0) ** 2))
    dx, dy = xs[far] - x0, ys[far] - y0
    if ((xs - x0) * dy - (ys - y0) * dx).any():
        return  # not collinear (Subdiv2D found no proper triangle): keep nearest values
    norm2 = dx * dx + dy * dy
    t_pts = ((xs - x0) * dx + (ys - y0) * dy) / norm2
    order = np.argsort(t_pts, kind="stable")
    t_pts, z_pts = t_pts[order], zs[order].astype(np.float64)
    lo_t = t_pts[0]
    hi_t = t_pts[-1]
    px0, px1 = xs.min(), xs.max()
    py0, py1 = ys.min(), ys.max()
    py, px = np.mgrid[py0 : py1 + 1, px0 : px1 + 1]
    on = ((px - x0) * dy - (py - y0) * dx) == 0
    t = ((px - x0) * dx + (py - y0) * dy) / norm2
    on &= (t >= lo_t) & (t <= hi_t)
    out[py[on], px[on]] = np.interp(t[on], t_pts, z_pts)


def linear_interpolation(
    sparse: NDArray[np.floating], *, valid: NDArray[np.bool_] | None = None
) -> NDArray[np.float32]:
    """Piecewise-linear interpolation over the Delaunay triangulation of the valid pixels.

    Inside each triangle the value is the barycentric blend of its three corner values, so a
    planar field is reproduced exactly (up to float rounding) inside the convex hull of the
    valid pixels, and valid pixels keep their value. When the valid pixels are collinear the
    hull is a segment, interpolated linearly along its length. Pixels outside the hull take
    the nearest valid value ([`nearest_interpolation`][vpp4dc.completion.baselines.nearest_interpolation]).

    Args:
        sparse: ``(H, W)`` map (float; any units). Empty pixels are 0 or NaN.
        valid: optional boolean ``(H, W)`` mask of the pixels to interpolate from (see
            [`nearest_interpolation`][vpp4dc.completion.baselines.nearest_interpolation]).

    Returns:
        ``(H, W)`` float32 dense map, in the units of ``sparse``.

    Raises:
        InputError: bad shape or dtype, or no valid pixel at all.
    """
    s, v = _sparse_and_valid(sparse, valid)
    h, w = s.shape
    out = nearest_interpolation(s, valid=v).astype(np.float64)
    ys, xs = np.nonzero(v)
    if len(ys) == 1:
        return out.astype(np.float32)
    tx = ty = area = np.empty((0, 3), np.int64)
    if len(ys) >= 3:
        tx, ty, area = _delaunay_triangles(xs, ys, h, w)
    if len(tx) == 0:  # two points, or all collinear: the hull is a segment
        _interpolate_on_segment(out, xs.astype(np.int64), ys.astype(np.int64), s[v])
        return out.astype(np.float32)
    tz = s[ty, tx].astype(np.float64)

    x0, x1 = tx.min(axis=1), tx.max(axis=1)
    y0, y1 = ty.min(axis=1), ty.max(axis=1)
    bw = x1 - x0 + 1
    sizes = bw * (y1 - y0 + 1)
    start = 0
    while start < len(sizes):
        # A chunk of triangles whose bounding boxes hold at most _CHUNK pixels in total.
        stop = start + 1 + int(np.searchsorted(np.cumsum(sizes[start + 1 :]), _CHUNK))
        stop = min(stop, len(sizes))
        sl = slice(start, stop)
        t = np.repeat(np.arange(start, stop), sizes[sl])
        offsets = np.cumsum(sizes[sl]) - sizes[sl]
        k = np.arange(len(t)) - np.repeat(offsets, sizes[sl])
        px = x0[t] + k % bw[t]
        py = y0[t] + k // bw[t]
        # Integer edge functions: exact inside/outside tests, >= 0 inside or on an edge.
        w0 = (tx[t, 1] - px) * (ty[t, 2] - py) - (tx[t, 2] - px) * (ty[t, 1] - py)
        w1 = (tx[t, 2] - px) * (ty[t, 0] - py) - (tx[t, 0] - px) * (ty[t, 2] - py)
        w2 = area[t] - w0 - w1
        ins = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        t, px, py, w0, w1, w2 = t[ins], px[ins], py[ins], w0[ins], w1[ins], w2[ins]
        val = (w0 * tz[t, 0] + w1 * tz[t, 1] + w2 * tz[t, 2]) / area[t]
        out[py, px] = val
        start = stop
    out[v] = s[v]  # exact hint values (the blend is exact there up to rounding)
    return out.astype(np.float32)


# --------------------------------------------------------------------------- named baselines


@runtime_checkable
class Baseline(Protocol):
    """A learning-free completion method that evaluations run next to VPP on the same hints."""

    @property
    def name(self) -> str:
        """Registry name, e.g. ``"nearest"``."""
        ...

    def complete(self, image: NDArray | None, sparse_depth: NDArray[np.float32]) -> NDArray[np.float32]:
        """``(H, W)`` float32 dense depth in metres (0 = no estimate) from ``(H, W)`` sparse depth."""
        ...


@attrs.frozen
class NearestBaseline:
    """Nearest-neighbour interpolation of the hints."""

    name: str = "nearest"

    def complete(self, image: NDArray | None, sparse_depth: NDArray[np.float32]) -> NDArray[np.float32]:
        return nearest_interpolation(sparse_depth)


@attrs.frozen
class LinearBaseline:
    """Linear interpolation over the Delaunay triangulation of the hints (nearest outside the hull)."""

    name: str = "linear"

    def complete(self, image: NDArray | None, sparse_depth: NDArray[np.float32]) -> NDArray[np.float32]:
        return linear_interpolation(sparse_depth)


@attrs.frozen
class IPBasicBaseline:
    """IP-Basic (Ku et al. 2018), the paper's "SCPU" classical baseline."""

    max_depth: float = 100.0
    extrapolate: bool = True
    blur: str = "bilateral"
    name: str = "ip_basic"

    def complete(self, image: NDArray | None, sparse_depth: NDArray[np.float32]) -> NDArray[np.float32]:
        from vpp4dc.completion.ip_basic import ip_basic

        return ip_basic(sparse_depth, max_depth=self.max_depth, extrapolate=self.extrapolate, blur=self.blur)  # type: ignore[arg-type]
