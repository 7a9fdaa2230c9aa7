"""The HTML report of an evaluation folder (see [`vpp4dc.evaluation.runner`][vpp4dc.evaluation.runner] for its layout).

One self-contained HTML file (inline CSS, no scripts, no network) next to the PNGs it shows:
aggregate tables per split with the best value of every column marked, then, for each
frame, the RGB image, the hints, the virtual pair, and each method's depth (one colour scale
shared by the frame) and error map.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from typing import Any

from vpp4dc.completion.methods import file_safe
from vpp4dc.evaluation.runner import METRIC_KEYS, SPLITS

_LOWER_IS_BETTER = {"mae": True, "rmse": True, "imae": True, "irmse": True, "rel": True, "coverage": False}
_UNITS = {"mae": "m", "rmse": "m", "imae": "1/km", "irmse": "1/km", "rel": "", "coverage": ""}
_SPLIT_TITLE = {"all": "all ground-truth pixels", "non_hint": "ground-truth pixels that are not hints"}

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}
th,td{border:1px solid #bbb;padding:.25em .6em;text-align:right}
th:first-child,td:first-child{text-align:left}
td.best{font-weight:bold;background:#e3f4e3}
.frame{margin:1.5em 0;border-top:1px solid #ccc}
.grid{display:flex;flex-wrap:wrap;gap:.6em}
figure{margin:0}
figure img{max-width:420px;display:block;border:1px solid #ddd}
figcaption{font-size:.85em;color:#555}
.note{color:#a33}
"""


def _fmt(value: float, key: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if key == "coverage" or key == "rel":
        return f"{100 * value:.2f}%"
    return f"{value:.4f}"


def _table(aggregate: dict[str, Any], split: str) -> str:
    labels = list(aggregate)
    best: dict[str, float] = {}
    for key in METRIC_KEYS:
        vals = [aggregate[m][split][key] for m in labels if not math.isnan(aggregate[m][split][key])]
        if vals:
            best[key] = min(vals) if _LOWER_IS_BETTER[key] else max(vals)
    head = "".join(f"<th>{k.upper() if k != 'coverage' else 'coverage'}{' (' + _UNITS[k] + ')' if _UNITS[k] else ''}</th>"
                   for k in METRIC_KEYS)
    rows = []
    for m in labels:
        cells = []
        for key in METRIC_KEYS:
            v = aggregate[m][split][key]
            cls = ' class="best"' if key in best and not math.isnan(v) and v == best[key] else ""
            cells.append(f"<td{cls}>{_fmt(v, key)}</td>")
        t = aggregate[m].get("time", {})
        secs = t.get("seconds", float("nan"))
        rows.append(f"<tr><td>{html.escape(m)}</td>{''.join(cells)}<td>{secs * 1e3:.0f}</td><td>{int(t.get('frames', 0))}</td></tr>")
    return (f"<h3>{html.escape(_SPLIT_TITLE.get(split, split))}</h3><table><tr><th>method</th>{head}"
            f"<th>ms / frame</th><th>frames</th></tr>{''.join(rows)}</table>")


def _figure(src: str, caption: str) -> str:
    return f'<figure><img src="{html.escape(src)}" alt="{html.escape(caption)}"><figcaption>{html.escape(caption)}</figcaption></figure>'


def write_report(out: str | Path, *, title: str = "vpp4dc evaluation") -> Path:
    """Write ``out/report.html`` from the records, tables and pictures in ``out``; return its path."""
    from vpp4dc.io import write_text

    out = Path(out)
    aggregate = json.loads((out / "metrics.json").read_text())
    run = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else {}
    labels = list(aggregate)
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    if run.get("dataset"):
        parts.append(f"<p>{html.escape(str(run['dataset']))}</p>")
    parts.append("<p>Errors on pixels with valid ground truth; coverage = share of those pixels given a value; "
                 "means over frames. The best value of each column is marked.</p>")
    sampling_notes = set()
    frames_dir = out / "frames"
    frame_names = sorted(p.name for p in frames_dir.iterdir() if p.is_dir()) if frames_dir.exists() else []
    non_metric = False
    for frame in frame_names:
        for label in labels:
            rec_path = frames_dir / frame / f"{file_safe(label)}.json"
            if rec_path.exists():
                rec = json.loads(rec_path.read_text())
                if rec.get("sampling"):
                    s = rec["sampling"]
                    sampling_notes.add(f"{s.get('method')} hints from the ground truth (seed {s.get('seed')})")
                non_metric |= not rec.get("metric", True)
                break
    if sampling_notes:
        parts.append(f"<p class='note'>Hints: {html.escape('; '.join(sorted(sampling_notes)))}.</p>")
    if non_metric:
        parts.append("<p class='note'>Some frames have no published calibration: their depth comes from a nominal "
                     "rig and is not metric; compare those in disparity.</p>")
    parts.append("<h2>Aggregate</h2>")
    for split in SPLITS:
        parts.append(_table(aggregate, split))
    parts.append("<h2>Frames</h2>")
    for frame in frame_names:
        d = frames_dir / frame
        figs = []
        for name, caption in (("rgb.png", "RGB"), ("hints.png", "hints"), ("gt.png", "ground truth"),
                              ("virtual_left.png", "virtual left"), ("virtual_right.png", "virtual right")):
            if (d / name).exists():
                figs.append(_figure(f"frames/{frame}/{name}", caption))
        for label in labels:
            for suffix, what in (("depth", "depth"), ("error", "error")):
                name = f"{file_safe(label)}_{suffix}.png"
                if (d / name).exists():
                    figs.append(_figure(f"frames/{frame}/{name}", f"{label} {what}"))
        err = d / "error.json"
        note = ""
        if err.exists():
            note = f"<p class='note'>failed: {html.escape(json.loads(err.read_text()).get('error', ''))}</p>"
        parts.append(f"<div class='frame'><h3>{html.escape(frame)}</h3>{note}<div class='grid'>{''.join(figs)}</div></div>")
    parts.append("</body></html>")
    return write_text(out / "report.html", "\n".join(parts))
