"""Sampling sparse hints from dense ground truth (when a dataset has no real sparse input), or a
random subset of a real sensor's sparse points (``source="sparse"``)."""

from __future__ import annotations

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError


@attrs.frozen
class HintSampling:
    """How hints were drawn, recorded next to every result that uses them.

    Attributes:
        method: ``"random"`` (uniform over valid pixels, without replacement), ``"scanlines"``
            or a reader's own (``"holdout"``).
        count: number of hints drawn.
        density: ``count`` / number of pixels they were drawn from (valid ground-truth pixels,
            or the real sparse points when ``source`` is ``"sparse"``).
        seed: seed of the ``numpy.random.Generator`` used.
        source: what they were drawn from: ``"gt"`` (the ground truth, default) or
            ``"sparse"`` (a random subset of a dataset's real sparse input).
    """

    method: str
    count: int
    density: float
    seed: int
    source: str = "gt"


def sample_random_hints(
    depth: NDArray[np.floating],
    *,
    count: int | None = None,
    density: float | None = None,
    seed: int = 0,
) -> tuple[NDArray[np.float32], HintSampling]:
    """Keep a random subset of the valid pixels of a dense depth map.

    Args:
        depth: ``(H, W)`` ground-truth depth in metres, 0/NaN/inf = invalid.
        count: number of hints (at most the number of valid pixels); or
        density: fraction (0, 1] of the valid pixels to keep.
        seed: seed of the generator.

    Returns:
        ``(H, W)`` float32 sparse depth (0 elsewhere) and the [`HintSampling`][vpp4dc.datasets.hint_sampling.HintSampling] record.

    Raises:
        InputError: not ``(H, W)``, not exactly one of ``count`` / ``density``, one out of
            range, no valid pixel, or more hints asked than there are valid pixels (the
            message names both numbers: the hints are never silently fewer than asked).
    """
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise InputError(f"depth: expected (H, W), got shape {d.shape}")
    if (count is None) == (density is None):
        raise InputError("give exactly one of count= or density=")
    valid = np.flatnonzero(np.isfinite(d).ravel() & (d.ravel() > 0))
    if valid.size == 0:
        raise InputError("depth: no valid pixel to sample hints from")
    if density is not None:
        if not (0 < density <= 1):
            raise InputError(f"density: must lie in (0, 1], got {density!r}")
        count = max(1, int(round(density * valid.size)))
    assert count is not None
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise InputError(f"count: must be an integer >= 1, got {count!r}")
    if count > valid.size:
        raise InputError(f"count: {count} hints asked for, but there are only {valid.size} valid pixels to draw "
                         "them from; ask for fewer hints")
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(valid, size=count, replace=False))
    out = np.zeros(d.size, dtype=np.float32)
    out[chosen] = d.ravel()[chosen]
    return out.reshape(d.shape), HintSampling("random", int(count), count / valid.size, int(seed))


from typing import TYPE_CHECKING  # noqa: E402  (kept next to the function that needs it)

if TYPE_CHECKING:  # only for the annotation below (no runtime import of camera here)
    from vpp4dc.geometry.camera import Intrinsics


def _check_scanline_options(
    d: NDArray[np.float32], lines: int, column_step: int, line_dropout: float, point_dropout: float, jitter: float
) -> None:
    """Raise InputError for a depth map that is not ``(H, W)`` or an option out of range."""
    if d.ndim != 2:
        raise InputError(f"depth: expected (H, W), got shape {d.shape}")
    if not isinstance(lines, (int, np.integer)) or lines < 1:
        raise InputError(f"lines: must be an integer >= 1, got {lines!r}")
    if not isinstance(column_step, (int, np.integer)) or column_step < 1:
        raise InputError(f"column_step: must be an integer >= 1, got {column_step!r}")
    for name, p in (("line_dropout", line_dropout), ("point_dropout", point_dropout)):
        if not (0 <= p < 1):
            raise InputError(f"{name}: must lie in [0, 1), got {p!r}")
    if not np.isfinite(jitter) or jitter < 0:
        raise InputError(f"jitter: must be a finite number of pixels >= 0, got {jitter!r}")


def _beam_span(valid: NDArray[np.bool_], rows: tuple[float, float] | None) -> tuple[float, float]:
    """``(top, bottom)`` rows spanned by the beams: ``rows``, or the first and last rows with valid depth."""
    if rows is None:
        filled = np.flatnonzero(valid.any(axis=1))
        return float(filled[0]), float(filled[-1])
    top, bottom = float(rows[0]), float(rows[1])
    if not (np.isfinite(top) and np.isfinite(bottom)) or top > bottom:
        raise InputError(f"rows: expected (top, bottom) with top <= bottom, got {rows!r}")
    return top, bottom


def sample_scanline_hints(
    depth: NDArray[np.floating],
    *,
    lines: int = 64,
    intrinsics: Intrinsics | None = None,
    rows: tuple[float, float] | None = None,
    jitter: float = 0.3,
    line_dropout: float = 0.0,
    point_dropout: float = 0.0,
    column_step: int = 1,
    seed: int = 0,
) -> tuple[NDArray[np.float32], HintSampling]:
    """Keep the valid pixels of a dense depth map that lie on LiDAR-like scan lines.

    A spinning LiDAR sweeps ``lines`` beams at fixed elevation angles. The beams are spread
    evenly in elevation between ``rows`` (default: the first and last image rows holding valid
    depth). With ``intrinsics`` a beam of elevation θ crosses column ``u`` at row
    ``cy + fy·tanθ·sqrt(1 + ((u - cx)/fx)²)`` (the gentle curve of a real scan line); without,
    the lines are straight rows (fy = image height, cy = image centre).

    Args:
        depth: ``(H, W)`` ground-truth depth in metres, 0/NaN/inf = invalid.
        lines: number of beams (>= 1).
        intrinsics: the camera, for the elevation spacing and the curvature of the lines.
        rows: ``(top, bottom)`` rows (at the principal point's column) spanned by the beams.
        jitter: standard deviation, in pixels, of a random vertical offset per line.
        line_dropout: probability that a whole line is missing (dead beam), in [0, 1).
        point_dropout: probability that a single return is missing, in [0, 1).
        column_step: keep one column in ``column_step`` along each line (random phase per line).
        seed: seed of the ``numpy.random.Generator`` (same seed, same hints).

    Returns:
        ``(H, W)`` float32 sparse depth (0 elsewhere) and ``HintSampling("scanlines", count,
        density, seed)``, ``count`` the number of hints and ``density`` = count / valid pixels.
    """
    d = np.asarray(depth, dtype=np.float32)
    _check_scanline_options(d, lines, column_step, line_dropout, point_dropout, jitter)
    valid = np.isfinite(d) & (d > 0)
    if not valid.any():
        raise InputError("depth: no valid pixel to sample hints from")
    h, w = d.shape
    if intrinsics is not None:
        fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    else:
        fx = fy = float(h)
        cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    top, bottom = _beam_span(valid, rows)
    rng = np.random.default_rng(seed)
    offsets = rng.normal(0.0, jitter, size=lines) if jitter > 0 else np.zeros(lines)
    alive = rng.random(lines) >= line_dropout
    phases = rng.integers(0, column_step, size=lines)
    t_top, t_bottom = np.arctan((top - cy) / fy), np.arctan((bottom - cy) / fy)
    tans = np.tan(np.linspace(t_top, t_bottom, lines) if lines > 1 else np.array([(t_top + t_bottom) / 2]))
    u = np.arange(w)
    stretch = np.sqrt(1.0 + ((u - cx) / fx) ** 2) if intrinsics is not None else np.ones(w)
    keep = np.zeros((h, w), dtype=bool)
    for i in range(lines):
        if not alive[i]:
            continue
        r = np.floor(cy + fy * tans[i] * stretch + offsets[i] + 0.5).astype(np.int64)
        cols = (u + phases[i]) % column_step == 0
        inside = cols & (r >= 0) & (r < h)
        keep[r[inside], u[inside]] = True
    keep &= valid
    if point_dropout > 0:
        keep &= rng.random((h, w)) >= point_dropout
    out = np.where(keep, d, np.float32(0.0)).astype(np.float32)
    count = int(keep.sum())
    return out, HintSampling("scanlines", count, count / int(valid.sum()), int(seed))
