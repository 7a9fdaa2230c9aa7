"""Loss curves drawn with OpenCV (no matplotlib dependency)."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

__all__ = ["plot_curves"]

_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]


def _ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if hi <= lo:
        return [lo]
    step = 10 ** math.floor(math.log10((hi - lo) / n))
    for m in (1, 2, 5, 10):
        if (hi - lo) / (m * step) <= n:
            step *= m
            break
    start = math.ceil(lo / step) * step
    return [start + i * step for i in range(int((hi - start) / step) + 1)]


def plot_curves(path: str | os.PathLike[str], series: Mapping[str, tuple[Sequence[float], Sequence[float]]], *,
                title: str = "", log_y: bool = True, size: tuple[int, int] = (900, 500)) -> Path:
    """Draw ``{name: (steps, values)}`` as lines on one chart and write it as a PNG.

    ``log_y`` plots log10 of the values (non-positive values are skipped). Returns the path.
    """
    w, h = size
    left, right, top, bottom = 80, 20, 40, 50
    img = np.full((h, w, 3), 255, np.uint8)
    pts = {}
    for name, (xs, ys) in series.items():
        x = np.asarray(xs, dtype=np.float64)
        y = np.asarray(ys, dtype=np.float64)
        keep = np.isfinite(x) & np.isfinite(y) & ((y > 0) if log_y else True)
        if keep.any():
            pts[name] = (x[keep], np.log10(y[keep]) if log_y else y[keep])
    if pts:
        x0 = min(float(v[0].min()) for v in pts.values())
        x1 = max(float(v[0].max()) for v in pts.values())
        y0 = min(float(v[1].min()) for v in pts.values())
        y1 = max(float(v[1].max()) for v in pts.values())
        x1 = x1 if x1 > x0 else x0 + 1
        pad = (y1 - y0) * 0.05 or 0.5
        y0, y1 = y0 - pad, y1 + pad

        def px(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            u = left + (x - x0) / (x1 - x0) * (w - left - right)
            v = top + (y1 - y) / (y1 - y0) * (h - top - bottom)
            return np.stack([u, v], axis=-1).round().astype(np.int32)

        grey = (200, 200, 200)
        for t in _ticks(y0, y1):
            (_, v), = px(np.array([x0]), np.array([t]))
            cv2.line(img, (left, int(v)), (w - right, int(v)), grey, 1)
            label = f"{10 ** t:.3g}" if log_y else f"{t:.3g}"
            cv2.putText(img, label, (5, int(v) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        for t in _ticks(x0, x1):
            (u, _), = px(np.array([t]), np.array([y0]))
            cv2.line(img, (int(u), top), (int(u), h - bottom), grey, 1)
            cv2.putText(img, f"{t:g}", (int(u) - 10, h - bottom + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                        cv2.LINE_AA)
        cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
        for i, (name, (x, y)) in enumerate(pts.items()):
            colour = _COLOURS[i % len(_COLOURS)][::-1]
            cv2.polylines(img, [px(x, y).reshape(-1, 1, 2)], False, colour, 1, cv2.LINE_AA)
            cv2.putText(img, name, (left + 10, top + 18 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1,
                        cv2.LINE_AA)
    cv2.putText(img, title, (left, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "step", (w // 2, h - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    p = Path(os.fspath(path))
    p.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV always encodes a uint8 image
        raise RuntimeError(f"could not encode {p}")
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_bytes(buf.tobytes())
    os.replace(tmp, p)
    return p
