"""The HTML report of an evaluation folder (see [`vpp4dc.evaluation.runner`][vpp4dc.evaluation.runner] for its layout).

One self-contained HTML file (inline CSS, no scripts, no network) next to the PNGs it shows:

* the settings the records were made with: the dataset (kind, root, frames), every reader
  option, the hints actually used (count per frame, how they were drawn, density over the
  image and over the ground truth) and the methods;
* aggregate tables per split (and the KITTI leaderboard's when the run scored it), the best
  value of every column marked unless every method ties there (at the precision shown);
* for each frame, the RGB image, hints, ground truth and virtual pair, then one row per
  method: its depth, its error map and that frame's metrics side by side. Each picture has a
  colour bar with its range under it; the ranges are one per frame (every depth picture of a
  frame shares the depth range, every error map the error range) and are stated with it.

The pictures and their ranges (``colors/<frame>.json``) are written during the run by
[`write_frame_pictures`][vpp4dc.evaluation.report.write_frame_pictures].
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpp4dc.completion.methods import file_safe, write_json
from vpp4dc.evaluation.runner import LEADERBOARD_KEYS, LEADERBOARD_PROTOCOL, METRIC_KEYS, SPLITS

__all__ = ["COLORS_DIR", "colors_path", "write_frame_pictures", "write_report"]

#: The folder of an evaluation output that holds, per frame, the colour ranges of its pictures
#: (``OUT/colors/<frame>.json``; outside ``frames/<frame>/``, whose JSON files are the records).
COLORS_DIR = "colors"


def colors_path(frame_dir: Path) -> Path:
    """The colour-range file of the frame whose pictures are in ``frame_dir``
    (``OUT/frames/<frame>`` -> ``OUT/colors/<frame>.json``)."""
    frame_dir = Path(frame_dir)
    return frame_dir.parent.parent / COLORS_DIR / f"{frame_dir.name}.json"

_LOWER_IS_BETTER = {"mae": True, "rmse": True, "imae": True, "irmse": True, "rel": True, "coverage": False}
_UNITS = {"mae": "m", "rmse": "m", "imae": "1/km", "irmse": "1/km", "rel": "", "coverage": ""}
_BOARD_UNITS = {"mae": "mm", "rmse": "mm", "imae": "1/km", "irmse": "1/km", "coverage": ""}
_SPLIT_TITLE = {"all": "all ground-truth pixels", "non_hint": "ground-truth pixels that are not hints",
                "kitti": "KITTI leaderboard"}
_BEST = ' class="best"'
_DEPTH_CMAP = "turbo"
_ERROR_SHARE = 0.05  # the error map is fully red at 5 % of the frame's far depth

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222;max-width:1500px}
table{border-collapse:collapse;margin:.5em 0 1.5em}
th,td{border:1px solid #bbb;padding:.25em .6em;text-align:right}
th:first-child,td:first-child{text-align:left}
table.settings td{text-align:left}
td.best{font-weight:bold;background:#e3f4e3}
.frame{margin:1.5em 0;border-top:1px solid #ccc}
.grid{display:flex;flex-wrap:wrap;gap:.8em;align-items:flex-start}
.method{display:flex;flex-wrap:wrap;gap:.8em;align-items:flex-start;margin:.8em 0}
.method h4{width:100%;margin:.2em 0}
figure{margin:0}
figure img{max-width:360px;display:block;border:1px solid #ddd}
figcaption{font-size:.85em;color:#555;max-width:360px}
.bar{position:relative;height:12px;max-width:360px;border:1px solid #999;margin-top:3px}
.ticks{position:relative;height:1.3em;max-width:360px;font-size:.75em;color:#333}
.ticks span{position:absolute;white-space:nowrap}
.range{font-size:.9em;color:#333}
table.frame-metrics{font-size:.85em;margin:0}
.note{color:#a33}
"""


def _fmt(value: Any, key: str) -> str:
    if not isinstance(value, (int, float)) or math.isnan(value):
        return "–"
    if key in ("coverage", "rel"):
        return f"{100 * value:.2f}%"
    return f"{value:.4f}"


def _marked(values: Sequence[Any], key: str) -> list[bool]:
    """Which values are the column's best, at the precision shown; none when every value ties."""
    shown = [_fmt(v, key) for v in values]
    real = [(v, s) for v, s in zip(values, shown) if s != "–"]
    if len({s for _, s in real}) < 2:  # one method, or every value the same: nothing to mark
        return [False] * len(values)
    best = (min if _LOWER_IS_BETTER[key] else max)(v for v, _ in real)
    return [s == _fmt(best, key) for s in shown]


def _table(aggregate: dict[str, Any], split: str) -> str:
    labels = [m for m in aggregate if isinstance(aggregate[m].get(split), dict)]
    if not labels:
        return ""
    keys, units = (LEADERBOARD_KEYS, _BOARD_UNITS) if split == "kitti" else (METRIC_KEYS, _UNITS)
    marks = {k: _marked([aggregate[m][split].get(k, float("nan")) for m in labels], k) for k in keys}
    head = "".join(f"<th>{k.upper() if k != 'coverage' else 'coverage'}{' (' + units[k] + ')' if units[k] else ''}</th>"
                   for k in keys)
    rows = []
    for i, m in enumerate(labels):
        cells = "".join(f"<td{_BEST if marks[k][i] else ''}>{_fmt(aggregate[m][split].get(k), k)}</td>" for k in keys)
        t = aggregate[m].get("time", {})
        secs = t.get("seconds", float("nan"))
        ms = "–" if not isinstance(secs, (int, float)) or math.isnan(secs) else f"{secs * 1e3:.0f}"
        rows.append(f"<tr><td>{html.escape(m)}</td>{cells}<td>{ms}</td><td>{int(t.get('frames', 0))}</td></tr>")
    note = f"<p class='range'>{html.escape(LEADERBOARD_PROTOCOL)}.</p>" if split == "kitti" else ""
    return (f"<h3>{html.escape(_SPLIT_TITLE.get(split, split))}</h3>{note}<table><tr><th>method</th>{head}"
            f"<th>ms / frame</th><th>frames</th></tr>{''.join(rows)}</table>")


# --- the pictures and their colour ranges (written during the run) ---------------------------


def _depth_span(sample: Any, outputs: Mapping[str, NDArray]) -> tuple[tuple[float, float] | None, str]:
    """The frame's depth colour range and where it comes from: the ground truth's 2nd..98th
    percentiles, else the hints', else the first method's."""
    from vpp4dc.visualize import depth_color_range

    candidates = [("the ground truth", sample.gt_depth), ("the hints", sample.sparse_depth)]
    candidates += [(f"{label}'s depth", np.nan_to_num(d, nan=0.0)) for label, d in outputs.items()]
    for source, depth in candidates:
        span = depth_color_range(depth)
        if span is not None:
            return span, source
    return None, "no depth"


def write_frame_pictures(frame_dir: Path, sample: Any, outputs: Mapping[str, NDArray],
                         completion: Any = None) -> dict[str, str]:
    """Write one frame's pictures into ``frame_dir`` (``OUT/frames/<frame>``) and their colour
    ranges into [`colors_path`][vpp4dc.evaluation.report.colors_path] (``OUT/colors/<frame>.json``);
    return ``{role: file name}``.

    Pictures: ``rgb.png``, ``gt.png``, ``hints.png`` (points grown to 3×3), ``virtual_left.png`` /
    ``virtual_right.png`` (when ``completion`` has a pair), ``<method>_depth.png`` and
    ``<method>_error.png`` per method of ``outputs`` (``{label: (H, W) depth in m}``). Every
    depth picture uses one range (``near_m`` .. ``far_m``: the ground truth's 2nd..98th
    percentiles; colour linear in inverse depth), every error map one range (0 .. ``max_m`` =
    5 % of ``far_m``; green -> yellow -> red; white: ground truth without prediction).
    The colour file: ``{"depth": {"cmap", "scale", "near_m", "far_m", "from"}, "error":
    {"scale", "max_m"}, "image": [H, W], "gt_pixels"}``.
    """
    from vpp4dc.io import write_image
    from vpp4dc.visualize import ERROR_SCALE, colorize_depth, colorize_error, pair_images

    gt = np.asarray(sample.gt_depth)
    span, source = _depth_span(sample, outputs)
    near, far = span if span is not None else (None, None)
    err_max = float(far) * _ERROR_SHARE if far is not None else 1.0
    files: dict[str, str] = {}

    def put(name: str, rgb: NDArray) -> None:
        write_image(frame_dir / name, rgb)
        files[name[:-4]] = name

    put("rgb.png", np.ascontiguousarray(sample.image))
    put("gt.png", colorize_depth(gt, vmin=near, vmax=far))
    put("hints.png", _dilate_points(colorize_depth(sample.sparse_depth, vmin=near, vmax=far), sample.sparse_depth > 0))
    if completion is not None and getattr(completion, "pair", None) is not None:
        left, right = pair_images(completion.pair)
        put("virtual_left.png", left)
        put("virtual_right.png", right)
    for label, depth in outputs.items():
        d = np.nan_to_num(depth, nan=0.0)
        put(f"{file_safe(label)}_depth.png", colorize_depth(d, vmin=near, vmax=far))
        put(f"{file_safe(label)}_error.png", colorize_error(d, gt, max_error=err_max))
    write_json(colors_path(frame_dir), {
        "depth": {"cmap": _DEPTH_CMAP, "scale": "inverse depth", "near_m": near, "far_m": far,
                  "from": f"2nd..98th percentiles of {source}"},
        "error": {"scale": ERROR_SCALE, "max_m": err_max},
        "image": [int(gt.shape[0]), int(gt.shape[1])],
        "gt_pixels": int((np.isfinite(gt) & (gt > 0)).sum()),
    })
    return files


def _dilate_points(rgb: NDArray[np.uint8], mask: NDArray[np.bool_]) -> NDArray[np.uint8]:
    """Make single hint pixels visible (3×3) in a picture."""
    import cv2

    grown = cv2.dilate(rgb, np.ones((3, 3), np.uint8))
    near = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    out = rgb.copy()
    out[near] = grown[near]
    return out


# --- colour bars ---------------------------------------------------------------------------


def _gradient(cmap: str, reverse: bool) -> str:
    from vpp4dc.visualize import color_ramp

    ramp = color_ramp(cmap, 11)
    ramp = ramp[::-1] if reverse else ramp
    stops = ", ".join(f"rgb({r},{g},{b}) {100 * i / (len(ramp) - 1):.0f}%" for i, (r, g, b) in enumerate(ramp))
    return f"linear-gradient(to right, {stops})"


def _bar(cmap: str, ticks: Sequence[tuple[float, str]], *, reverse: bool, what: str) -> str:
    """A colour bar under a picture: the scale and labels at positions 0..1."""
    spans = "".join(
        f"<span style='left:{100 * x:.1f}%;transform:translateX(-{100 * x:.0f}%)'>{html.escape(t)}</span>"
        for x, t in ticks)
    return (f"<div class='bar' title='{html.escape(what)}' style='background:{_gradient(cmap, reverse)}'></div>"
            f"<div class='ticks'>{spans}</div>")


def _depth_bar(colors: Mapping[str, Any]) -> str:
    from vpp4dc.visualize import depth_ticks

    d = colors.get("depth") or {}
    near, far = d.get("near_m"), d.get("far_m")
    if not isinstance(near, (int, float)) or not isinstance(far, (int, float)):
        return ""
    ticks = [(x, f"{v:.3g} m") for x, v in depth_ticks(float(near), float(far), 5)]
    return _bar(str(d.get("cmap", _DEPTH_CMAP)), ticks, reverse=True, what="depth colour bar, near to far")


def _error_bar(colors: Mapping[str, Any]) -> str:
    e = colors.get("error") or {}
    top = e.get("max_m")
    if not isinstance(top, (int, float)):
        return ""
    ticks = [(x, f"{x * float(top):.3g} m" if x else "0") for x in (0.0, 0.5, 1.0)]
    return _bar(str(e.get("scale", "green-red")), ticks, reverse=False, what="error colour bar")


def _range_text(colors: Mapping[str, Any]) -> str:
    d, e = colors.get("depth") or {}, colors.get("error") or {}
    if not isinstance(d.get("near_m"), (int, float)):
        return ""
    return (f"<p class='range'>Colour ranges of this frame: depth {d['near_m']:.3g} m (near, warm) to "
            f"{d['far_m']:.3g} m (far, cold), linear in inverse depth, from the {html.escape(str(d.get('from', '')))}"
            f", shared by every depth picture below; error 0 (green) to {float(e.get('max_m', 0)):.3g} m (red) "
            "and above, white where ground truth has no prediction, shared by every error map.</p>")


def _figure(src: str, caption: str, bar: str = "") -> str:
    return (f'<figure><img src="{html.escape(src)}" alt="{html.escape(caption)}">{bar}'
            f'<figcaption>{html.escape(caption)}</figcaption></figure>')


# --- the settings the records were made with -----------------------------------------------


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # a missing or damaged file: that part is left out
        return None


def _option_text(options: Mapping[str, Any]) -> str:
    if not options:
        return "the reader's defaults"
    return ", ".join(f"{k} = {json.dumps(v)}" for k, v in sorted(options.items()))


def _hint_text(records: Sequence[Mapping[str, Any]], colors: Sequence[Mapping[str, Any]], described: str) -> str:
    """The hints used, with their count and density as measured on the records."""
    counts = [int(r["hints"]) for r in records if isinstance(r.get("hints"), (int, float))]
    if not counts:
        return described or "unknown (no record)"
    span = f"{counts[0]}" if min(counts) == max(counts) else f"{min(counts)}..{max(counts)} (mean {np.mean(counts):.0f})"
    parts = [f"{span} per frame"]
    pixels = [c["image"][0] * c["image"][1] for c in colors if isinstance(c.get("image"), list) and len(c["image"]) == 2]
    gt = [int(r["metrics"]["all"]["n"]) for r in records
          if isinstance(r.get("metrics"), dict) and isinstance(r["metrics"].get("all"), dict) and r["metrics"]["all"].get("n")]
    if pixels:
        parts.append(f"density {100 * np.mean(counts) / np.mean(pixels):.3g}% of the image pixels")
    if gt:
        parts.append(f"{100 * np.mean(counts) / np.mean(gt):.3g}% of the valid ground-truth pixels")
    return "; ".join(parts) + f" ({'; '.join(sorted({_hint_source(r.get('sampling')) for r in records}))})"


def _hint_source(sampling: Any) -> str:
    """How one record's hints were drawn, in words."""
    if not isinstance(sampling, Mapping):
        return "the real sparse input, as it is"
    seed = f", seed {sampling.get('seed')}"
    if sampling.get("source") == "sparse":
        return f"{sampling.get('method')} hints from the real sparse input{seed}"
    return f"{sampling.get('method')} hints from the ground truth{seed}"


def _settings(run: Mapping[str, Any], records: Sequence[Mapping[str, Any]], colors: Sequence[Mapping[str, Any]],
              n_frames: int) -> str:
    """The settings table: dataset, reader options, hints, methods, frames."""
    data = next((r["determinants"].get("data") for r in records if isinstance(r.get("determinants"), dict)), None)
    dataset = data.get("dataset") if isinstance(data, dict) else None
    rows: list[tuple[str, str]] = []
    if isinstance(dataset, dict):
        rows.append(("dataset", f"{dataset.get('kind', '?')} at {dataset.get('root', '?')}"))
        rows.append(("reader options", _option_text(dataset.get("options") or {})))
    elif run.get("dataset"):
        rows.append(("dataset", str(run["dataset"])))
        rows.append(("reader options", "not recorded (in-memory samples)"))
    rows.append(("frames", f"{n_frames} in this report"))
    rows.append(("hints", _hint_text(records, colors, str(run.get("hints", "")))))
    methods = run.get("methods") or []
    if methods:
        rows.append(("methods", "; ".join(_method_text(m) for m in methods)))
    if any(isinstance(r.get("metrics"), dict) and "kitti" in r["metrics"] for r in records):
        rows.append(("scoring", LEADERBOARD_PROTOCOL + "; also the paper's metres"))
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    return f"<h2>Settings</h2><table class='settings'>{body}</table>"


def _method_text(method: Any) -> str:
    """``"vpp-sgm-random: VPP, matcher sgm, pattern random, baseline per frame"``, ``"nearest: baseline"``."""
    if not isinstance(method, dict):
        return str(method)
    label, name = str(method.get("label") or method.get("name") or "?"), str(method.get("name", "?"))
    opts = f" {json.dumps(method['options'], sort_keys=True)}" if method.get("options") else ""
    if method.get("kind") != "vpp":
        return f"{label}: baseline {name}{opts}" if label != name or opts else f"{label}: baseline"
    baseline = method.get("baseline_m")
    parts = [f"matcher {name}{opts}", f"pattern {method.get('pattern')}",
             f"baseline {baseline:g} m" if isinstance(baseline, (int, float)) else "baseline per frame"]
    if method.get("fusion"):
        parts.append(f"fusion {json.dumps(method['fusion'])}")
    return f"{label}: VPP, " + ", ".join(parts)


# --- the frames ----------------------------------------------------------------------------


_SHORT_SPLIT = {"all": "all GT pixels", "non_hint": "GT not hints", "kitti": "KITTI (mm, 1/km)"}


def _frame_metrics(record: Mapping[str, Any] | None) -> str:
    """One method's metrics on one frame, a small table (splits as rows; metres and 1/km, the
    leaderboard's row in its own units)."""
    metrics = record.get("metrics") if isinstance(record, Mapping) else None
    if not isinstance(metrics, Mapping):
        return "<p class='note'>no record</p>"
    rows = []
    for split in (*SPLITS, "kitti"):
        vals = metrics.get(split)
        if not isinstance(vals, Mapping):
            continue
        keys = LEADERBOARD_KEYS if split == "kitti" else METRIC_KEYS  # in the columns of METRIC_KEYS
        cells = "".join(f"<td>{_fmt(vals.get(k), k) if k in keys else '–'}</td>" for k in METRIC_KEYS)
        rows.append(f"<tr><td>{html.escape(_SHORT_SPLIT.get(split, split))}</td>{cells}</tr>")
    if not rows:
        return "<p class='note'>no metrics</p>"
    head = "".join(f"<th>{k.upper() if k != 'coverage' else 'coverage'}{' (' + _UNITS[k] + ')' if _UNITS[k] else ''}</th>"
                   for k in METRIC_KEYS)
    secs = record.get("seconds") if isinstance(record, Mapping) else None
    time_note = f"<p class='range'>{secs * 1e3:.0f} ms</p>" if isinstance(secs, (int, float)) else ""
    return (f"<div><table class='frame-metrics'><tr><th>this frame</th>{head}</tr>{''.join(rows)}</table>"
            f"{time_note}</div>")


def _frame_section(d: Path, frame: str, labels: Sequence[str], records: Mapping[str, Any],
                   colors: Mapping[str, Any]) -> str:
    """One frame: its inputs, then each method's depth, error and metrics side by side."""
    rel = f"frames/{frame}"
    inputs = []
    for name, caption, bar in (("rgb.png", "RGB", ""), ("hints.png", "hints", _depth_bar(colors)),
                               ("gt.png", "ground truth", _depth_bar(colors)),
                               ("virtual_left.png", "virtual left", ""), ("virtual_right.png", "virtual right", "")):
        if (d / name).exists():
            inputs.append(_figure(f"{rel}/{name}", caption, bar))
    rows = []
    for label in labels:
        safe = file_safe(label)
        figs = [_figure(f"{rel}/{safe}_{suffix}.png", f"{label} {what}", bar)
                for suffix, what, bar in (("depth", "depth", _depth_bar(colors)), ("error", "error", _error_bar(colors)))
                if (d / f"{safe}_{suffix}.png").exists()]
        if figs or label in records:
            rows.append(f"<div class='method'><h4>{html.escape(label)}</h4>{''.join(figs)}"
                        f"{_frame_metrics(records.get(label))}</div>")
    err = _read_json(d / "error.json")
    note = f"<p class='note'>failed: {html.escape(str(err.get('error', '')))}</p>" if isinstance(err, dict) else ""
    return (f"<div class='frame'><h3>{html.escape(frame)}</h3>{note}{_range_text(colors)}"
            f"<div class='grid'>{''.join(inputs)}</div>{''.join(rows)}</div>")


def write_report(out: str | Path, *, title: str = "vpp4dc evaluation") -> Path:
    """Write ``out/report.html`` from the records, tables and pictures in ``out``; return its path.

    Raises:
        MissingFileError: ``out`` holds no ``metrics.json`` (not an evaluation folder).
        OutputError: the report cannot be written.
    """
    from vpp4dc.errors import MissingFileError
    from vpp4dc.io import write_text

    out = Path(out)
    aggregate = _read_json(out / "metrics.json")
    if not isinstance(aggregate, dict):
        raise MissingFileError(f"{out / 'metrics.json'}: missing or unreadable; is {out} an evaluation folder "
                               "(vpp4dc eval -o)?")
    run = _read_json(out / "run.json")
    run = run if isinstance(run, dict) else {}
    labels = list(aggregate)
    frames_dir = out / "frames"
    names = sorted(p.name for p in frames_dir.iterdir() if p.is_dir()) if frames_dir.exists() else []
    by_frame: dict[str, dict[str, Any]] = {}
    colors: dict[str, dict[str, Any]] = {}
    for frame in names:
        found = {label: _read_json(frames_dir / frame / f"{file_safe(label)}.json") for label in labels}
        by_frame[frame] = {k: v for k, v in found.items() if isinstance(v, dict)}
        c = _read_json(colors_path(frames_dir / frame))
        colors[frame] = c if isinstance(c, dict) else {}
    records = [r for f in names for r in by_frame[f].values()]
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>",
             _settings(run, records, list(colors.values()), len(names)),
             "<p>Errors on pixels with valid ground truth; coverage = share of those pixels given a value; "
             "means over frames. The best value of each column is marked (not when every method ties).</p>"]
    if any(not r.get("metric", True) for r in records):
        parts.append("<p class='note'>Some frames have no published calibration: their depth comes from a nominal "
                     "rig and is not metric; compare those in disparity.</p>")
    parts.append("<h2>Aggregate</h2>")
    parts += [_table(aggregate, split) for split in (*SPLITS, "kitti")]
    if (out / "sparsification.png").exists():  # vpp4dc.evaluation.sparsification.plot_sparsification
        parts.append("<h2>Sparsification (confidence)</h2><p>AUSE / AURG per method: the <code>ause_*</code>, "
                     "<code>aurg_*</code> columns of metrics.csv (<code>hint_*</code>: distance to the nearest hint)."
                     "</p>" + _figure("sparsification.png", "sparsification curves", ""))
    parts.append("<h2>Frames</h2>")
    parts += [_frame_section(frames_dir / f, f, labels, by_frame[f], colors[f]) for f in names]
    parts.append("</body></html>")
    return write_text(out / "report.html", "\n".join(parts))
