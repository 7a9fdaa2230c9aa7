"""Parameter sweeps of the paper: virtual baseline (its Fig. 6) and patch size × adaptive × padding (its Tab. 1).

Each sweep is an [`vpp4dc.evaluation.runner.evaluate`][vpp4dc.evaluation.runner.evaluate] run over a grid of VPP methods (so it is
resumable and keeps per-frame records), followed by a table (CSV and Markdown) and, for the
baseline sweep, a line plot drawn with OpenCV (no plotting dependency).
"""

from __future__ import annotations

import csv
import io as _io
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vpp4dc.completion.methods import MethodSpec
from vpp4dc.evaluation.runner import evaluate


def baseline_methods(matcher: str, pattern: str, baselines: Sequence[float], options: dict[str, Any]) -> list[MethodSpec]:
    """One VPP method per virtual baseline (metres)."""
    return [
        MethodSpec(label=f"b={b:g}", kind="vpp", name=matcher, options=dict(options), pattern=pattern, baseline_m=float(b))
        for b in baselines
    ]


def patch_methods(matcher: str, sizes: Sequence[int], options: dict[str, Any]) -> list[MethodSpec]:
    """The Tab. 1 grid: patch size × (random | adaptive) × (padding on | off)."""
    out = []
    for size in sizes:
        for pattern in ("random", "adaptive"):
            for pad in (True, False):
                out.append(MethodSpec(
                    label=f"{pattern}-{size}x{size}-{'pad' if pad else 'nopad'}", kind="vpp", name=matcher,
                    options=dict(options), pattern=pattern, pattern_options={"patch_size": int(size)},
                    projector_options={"pad": pad},
                ))
    return out


def _table(rows: list[dict[str, Any]], cols: list[str]) -> tuple[str, str]:
    buf = _io.StringIO()
    w = csv.writer(buf)
    w.writerow(cols)
    for r in rows:
        w.writerow([r[c] if not isinstance(r[c], float) else f"{r[c]:.6g}" for c in cols])
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        md.append("| " + " | ".join(f"{r[c]:.4f}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
    return buf.getvalue(), "\n".join(md) + "\n"


def plot_curve(xs: Sequence[float], ys: Sequence[float], path: Path, *, xlabel: str, ylabel: str, title: str) -> Path:
    """A small line plot as PNG (OpenCV drawing), x on a log scale."""
    from vpp4dc.io import write_image

    w, h, m = 640, 420, 60
    img = np.full((h, w, 3), 255, np.uint8)
    lx = np.log10(np.asarray(xs, dtype=float))
    y = np.asarray(ys, dtype=float)
    ok = np.isfinite(y)
    x0, x1 = float(lx.min()), float(lx.max()) if lx.max() > lx.min() else float(lx.min()) + 1
    y0, y1 = (float(np.nanmin(y)), float(np.nanmax(y))) if ok.any() else (0.0, 1.0)
    if y1 <= y0:
        y1 = y0 + 1e-6
    def px(a: float, b: float) -> tuple[int, int]:
        return (int(m + (a - x0) / (x1 - x0) * (w - 2 * m)), int(h - m - (b - y0) / (y1 - y0) * (h - 2 * m)))
    cv2.rectangle(img, (m, m), (w - m, h - m), (0, 0, 0), 1)
    pts = [px(a, b) for a, b, k in zip(lx, y, ok) if k]
    for p, q in zip(pts, pts[1:]):
        cv2.line(img, p, q, (200, 60, 30), 2, cv2.LINE_AA)
    for (a, b, k), x in zip(zip(lx, y, ok), xs):
        if k:
            cv2.circle(img, px(a, b), 4, (200, 60, 30), -1, cv2.LINE_AA)
            cv2.putText(img, f"{x:g}", (px(a, b)[0] - 12, h - m + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, f"{y1:.3g}", (4, m + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, f"{y0:.3g}", (4, h - m), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, xlabel, (w // 2 - 80, h - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    cv2.putText(img, ylabel, (4, m - 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    cv2.putText(img, title, (m, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1)
    return write_image(path, img)


def run_sweep(
    kind: str,
    samples: Iterable[Any],
    out: str | Path,
    *,
    matcher: str = "sgm",
    options: dict[str, Any] | None = None,
    pattern: str = "random",
    baselines: Sequence[float] = (0.05, 0.1, 0.2, 0.3, 0.54, 1.0),
    sizes: Sequence[int] = (1, 3, 5, 7),
    total: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the ``"baseline"`` or ``"patch"`` sweep; write ``table.csv``, ``table.md`` (and ``curve.png``).

    Returns ``{"rows", "failures", "hints" (the hints the records hold, in words), "recomputed"
    (records on disk made with other settings, recomputed)}``; see
    [`evaluate`][vpp4dc.evaluation.runner.evaluate] for what a rerun reuses."""
    from vpp4dc.io import write_text

    out = Path(out)
    options = dict(options or {})
    if kind == "baseline":
        methods = baseline_methods(matcher, pattern, baselines, options)
    elif kind == "patch":
        methods = patch_methods(matcher, sizes, options)
    else:
        from vpp4dc.errors import InputError

        raise InputError(f"sweep: expected 'baseline' or 'patch', got {kind!r}")
    summary = evaluate(samples, methods, out, images=False, total=total, progress=progress,
                       dataset_note=f"{kind} sweep, matcher {matcher}")
    rows = []
    best = min((summary.aggregate[m.label]["non_hint"]["mae"] for m in methods
                if not math.isnan(summary.aggregate[m.label]["non_hint"]["mae"])), default=float("nan"))
    for m in methods:
        a = summary.aggregate[m.label]["non_hint"]
        row: dict[str, Any] = {"method": m.label}
        if kind == "baseline":
            row["baseline_m"] = float(m.baseline_m or 0.0)
        else:
            row.update(pattern=m.pattern, patch=m.pattern_options["patch_size"], padding=m.projector_options["pad"])
        row.update(mae=a["mae"], rmse=a["rmse"], relative_mae=a["mae"] / best if best and not math.isnan(best) else float("nan"))
        rows.append(row)
    cols = list(rows[0])
    text_csv, text_md = _table(rows, cols)
    write_text(out / "table.csv", text_csv)
    write_text(out / "table.md", text_md)
    if kind == "baseline":
        plot_curve([r["baseline_m"] for r in rows], [r["relative_mae"] for r in rows], out / "curve.png",
                   xlabel="virtual baseline (m)", ylabel="MAE / best MAE", title=f"VPP + {matcher}: baseline sweep")
    return {"rows": rows, "failures": summary.failures, "hints": summary.hints, "recomputed": summary.recomputed}
