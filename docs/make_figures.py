"""Draw the documentation's figures with vpp4dc itself, on the embedded Motorcycle sample.

Run from the repository root (``make figures``; needs ``vpp4dc[demo]`` for the sample and
``vpp4dc-onnx`` for the shipped network)::

    python docs/make_figures.py [--out docs/img] [--only pipeline,patterns,...]

Every picture is made from the arrays the library returns (no hand-drawn data):

- ``pipeline.png``: RGB + hints -> virtual left / right -> disparity -> depth -> error, one frame.
- ``getting_started.png``: input RGB, hints, the network's depth, its error against the ground truth.
- ``patterns_closeup.png``: the same hints painted with the random and the adaptive pattern.
- ``occlusion_padding.png``: a small synthetic scene whose hints need left padding and occlude.
- ``baseline_sweep.png``: VPP + SGM MAE against the virtual baseline on the sample.

The figures are checked in; rerun this script after a change to the projector or the network.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any, Callable, Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from vpp4dc import (
    AdaptivePattern,
    Hints,
    Pipeline,
    RandomPattern,
    VirtualPatternProjector,
    VirtualRig,
    create_matcher,
)
from vpp4dc.datasets import motorcycle
from vpp4dc.visualize import colorize_depth, colorize_disparity, colorize_error, pair_images

Image = NDArray[np.uint8]
WHITE = (255, 255, 255)
INK = (40, 40, 40)
ACCENT = (30, 110, 200)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def write_png(path: Path, img: Image, colours: int = 96) -> None:
    """Write an RGB uint8 image as a compressed PNG, with a ``colours``-entry palette when Pillow
    is installed (the figures stay small enough to check in)."""
    try:
        from PIL import Image as PILImage
    except ImportError:
        ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if not ok:
            raise RuntimeError(f"could not encode {path}") from None
        path.write_bytes(buf.tobytes())
    else:
        PILImage.fromarray(img).quantize(colours, dither=PILImage.Dither.NONE).save(path, optimize=True)
    print(f"wrote {path} ({path.stat().st_size // 1024} KiB, {img.shape[1]}x{img.shape[0]})")


def fit(img: Image, width: int, *, nearest: bool = False) -> Image:
    """Scale ``img`` to ``width`` pixels wide, keeping its aspect ratio."""
    h, w = img.shape[:2]
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA
    return np.asarray(cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=interp), np.uint8)


def captioned(img: Image, title: str, note: str = "") -> Image:
    """``img`` with a white caption strip (title, optional second line) below it."""
    strip = np.full((40 if note else 24, img.shape[1], 3), 255, np.uint8)
    cv2.putText(strip, title, (4, 17), FONT, 0.5, INK, 1, cv2.LINE_AA)
    if note:
        cv2.putText(strip, note, (4, 34), FONT, 0.4, (110, 110, 110), 1, cv2.LINE_AA)
    return np.concatenate([img, strip], axis=0)


def row(panels: Sequence[Image], arrows: Sequence[str | None], gap: int = 46) -> Image:
    """Panels left to right (same height) with a connector in the gap after each: None (none),
    ``"+"``, ``"text"`` (an arrow to the right, labelled) or ``"<text"`` (an arrow to the left)."""
    height = max(p.shape[0] for p in panels)
    parts: list[Image] = []
    for i, p in enumerate(panels):
        pad = np.full((height - p.shape[0], p.shape[1], 3), 255, np.uint8)
        parts.append(np.concatenate([p, pad], axis=0))
        if i < len(panels) - 1:
            g = np.full((height, gap, 3), 255, np.uint8)
            label = arrows[i] if i < len(arrows) else None
            y = height // 2 - 12
            if label == "+":
                cv2.putText(g, "+", (gap // 2 - 9, y + 9), FONT, 1.0, ACCENT, 2, cv2.LINE_AA)
            elif label is not None:
                ends = ((gap - 5, y), (4, y)) if label.startswith("<") else ((4, y), (gap - 5, y))
                cv2.arrowedLine(g, ends[0], ends[1], ACCENT, 2, cv2.LINE_AA, tipLength=0.3)
                for k, word in enumerate(label.lstrip("<").split("\n")):
                    cv2.putText(g, word, (2, y + 18 + 13 * k), FONT, 0.36, ACCENT, 1, cv2.LINE_AA)
            parts.append(g)
    return np.concatenate(parts, axis=1)


def stack(rows: Sequence[Image], gap: int = 10) -> Image:
    """Rows top to bottom, left aligned on a white background."""
    width = max(r.shape[1] for r in rows)
    out: list[Image] = []
    for r in rows:
        out.append(np.concatenate([r, np.full((r.shape[0], width - r.shape[1], 3), 255, np.uint8)], axis=1))
        out.append(np.full((gap, width, 3), 255, np.uint8))
    return np.concatenate(out[:-1], axis=0)


def show_hints(sparse: NDArray[np.float32], vmin: float, vmax: float, radius: int = 1) -> Image:
    """The sparse depth coloured like the depth maps, each hint grown to a visible dot (grey = none)."""
    coloured = colorize_depth(sparse, vmin=vmin, vmax=vmax)
    valid = (sparse > 0).astype(np.uint8)
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    grown = cv2.dilate(coloured, kernel)
    mask = cv2.dilate(valid, kernel) > 0
    out = np.full(coloured.shape, 235, np.uint8)
    out[mask] = grown[mask]
    return out


class Frame:
    """The embedded sample completed by the shipped network (the default method)."""

    def __init__(self) -> None:
        self.sample = motorcycle(density=0.05, seed=0)
        s = self.sample
        self.rig = VirtualRig(s.intrinsics, baseline=s.baseline)
        self.pipe = Pipeline(rig=self.rig, matcher=create_matcher("onnx", model="vpp-synth"), pattern=AdaptivePattern())
        self.out = self.pipe.complete(s.image, s.sparse_depth)
        gt = s.gt_depth
        self.vmin, self.vmax = float(gt[gt > 0].min()), float(gt.max())
        holes = (s.sparse_depth == 0) & (gt > 0)
        err = np.abs(self.out.depth - gt)[holes & np.isfinite(self.out.depth)]
        self.mae = float(err.mean())

    def depth(self) -> Image:
        return colorize_depth(np.nan_to_num(self.out.depth), vmin=self.vmin, vmax=self.vmax)

    def error(self) -> Image:
        return colorize_error(np.nan_to_num(self.out.depth), self.sample.gt_depth, max_error=0.2)


def pipeline_figure(frame: Frame, out: Path) -> None:
    """RGB + hints -> virtual pair -> disparity -> depth -> error, from one real completion."""
    s, res = frame.sample, frame.out
    assert res.pair is not None
    left, right = pair_images(res.pair)
    w = 230
    n = int((s.sparse_depth > 0).sum())
    top = row([
        captioned(fit(s.image, w), "RGB image", f"{s.image.shape[1]}x{s.image.shape[0]} px"),
        captioned(fit(show_hints(s.sparse_depth, frame.vmin, frame.vmax, 2), w), "sparse hints", f"{n} depths (5%)"),
        captioned(fit(left, w), "virtual left", f"patterns painted, padded {res.pair.pad_left} px"),
        captioned(fit(right, w), "virtual right", "same patterns at x - d"),
    ], ["+", "d=bf/z\npaint", None])
    bottom = row([
        captioned(fit(colorize_depth(s.gt_depth, vmin=frame.vmin, vmax=frame.vmax), w), "ground truth",
                  "Middlebury 2014 (scoring only)"),
        captioned(fit(frame.error(), w), "error", f"0-0.2 m, MAE {frame.mae:.3f} m"),
        captioned(fit(frame.depth(), w), "dense depth", "z = b f / d"),
        captioned(fit(colorize_disparity(res.disparity), w), "matcher disparity", "vpp-synth (ONNX Runtime)"),
    ], [None, "<", "<z=bf/d"])
    arrow = np.full((26, top.shape[1], 3), 255, np.uint8)
    x = top.shape[1] - w // 2
    cv2.arrowedLine(arrow, (x, 2), (x, 24), ACCENT, 2, cv2.LINE_AA, tipLength=0.3)
    cv2.putText(arrow, "stereo matcher (any plugin)", (x - 250, 18), FONT, 0.45, ACCENT, 1, cv2.LINE_AA)
    write_png(out / "pipeline.png", stack([top, arrow, bottom], gap=0))


def getting_started_figure(frame: Frame, out: Path) -> None:
    """Input -> output -> error of the default method on the embedded sample."""
    s = frame.sample
    w = 250
    fig = row([
        captioned(fit(s.image, w), "input: RGB"),
        captioned(fit(show_hints(s.sparse_depth, frame.vmin, frame.vmax, 2), w), "input: 5% hints"),
        captioned(fit(frame.depth(), w), "output: depth", "near = warm, far = cold"),
        captioned(fit(frame.error(), w), "error vs ground truth", f"0-0.2 m, MAE {frame.mae:.3f} m"),
    ], ["+", "vpp4dc", None])
    write_png(out / "getting_started.png", fig)


def patterns_figure(frame: Frame, out: Path) -> None:
    """A close-up of the same hints painted with the random and with the adaptive pattern."""
    s = frame.sample
    y0, x0, size, zoom = 150, 300, 64, 4
    views = []
    for pattern in (RandomPattern(), AdaptivePattern()):
        res = Pipeline(rig=frame.rig, matcher=create_matcher("sgm"), pattern=pattern).complete(s.image, s.sparse_depth)
        assert res.pair is not None
        left, _ = pair_images(res.pair)
        views.append(left[y0:y0 + size, x0 + res.pair.pad_left:x0 + res.pair.pad_left + size])
    crop = s.image[y0:y0 + size, x0:x0 + size]
    big = [fit(np.ascontiguousarray(v), size * zoom, nearest=True) for v in (crop, *views)]
    fig = row([
        captioned(big[0], "RGB (64x64 crop)"),
        captioned(big[1], "random 5x5 patches", "one value per pixel"),
        captioned(big[2], "adaptive 5x5 patches", "taps follow the image"),
    ], [None, None], gap=12)
    write_png(out / "patterns_closeup.png", fig)


def synthetic_hints() -> tuple[Hints, NDArray[np.float32]]:
    """A 48x96 scene: a far wall (d = 5 px), a near post at the left edge (d = 14 px, needs
    padding) and a near box (d = 17 px) that hides the wall hints just left of it in the target."""
    h, w = 48, 96
    ys, xs = np.mgrid[3:h - 2:6, 3:w - 2:6]
    ys, xs = ys.ravel(), xs.ravel()
    post = (xs <= 9) & (ys >= 9) & (ys <= 39)
    box = (xs >= 50) & (xs <= 76) & (ys >= 12) & (ys <= 36)
    disp = np.where(box, 17.0, np.where(post, 14.0, 5.0))
    image = np.full((h, w, 3), 90, np.float32)
    image[12:37, 50:77] = 200
    image[9:40, 0:10] = 160
    return Hints(y=ys, x=xs, disparity=disp, shape=(h, w)), image


def occlusion_figure(out: Path) -> None:
    """Left padding and occlusions on a synthetic scene, drawn from the projector's own masks."""
    hints, image = synthetic_hints()
    zoom = 5
    panels = []
    for pad in (True, False):
        pair = VirtualPatternProjector(pad=pad).project(hints, RandomPattern(patch_size=3), image,
                                                         np.random.default_rng(0))
        left, right = pair_images(pair)
        left = left.copy()
        left[pair.occluded] = (255, 40, 40)   # re-projects the box's pattern: occluded in the target
        views = [fit(v, v.shape[1] * zoom, nearest=True) for v in (left, right)]
        for v in views:
            if pair.pad_left:
                cv2.line(v, (pair.pad_left * zoom, 0), (pair.pad_left * zoom, v.shape[0]), (250, 200, 0), 1)
        note = (f"padded {pair.pad_left} px on the left (yellow line)" if pad
                else "pad=False: points that leave the image are dropped")
        panels.append(row([captioned(views[0], "reference (left)", "red: occluded hints"),
                           captioned(views[1], "target (right)", note)], [None], gap=12))
    write_png(out / "occlusion_padding.png", stack(panels))


def sweep_figure(out: Path) -> None:
    """VPP + SGM on the sample at several virtual baselines (``vpp4dc sweep baseline``'s curve)."""
    from vpp4dc.evaluation.sweep import run_sweep

    sample = motorcycle(density=0.05, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        result = run_sweep("baseline", [sample], tmp, matcher="sgm", baselines=(0.02, 0.05, 0.1, 0.193, 0.3, 0.5),
                           progress=False)
        curve = cv2.imread(str(Path(tmp) / "curve.png"))
        if curve is None:
            raise RuntimeError("run_sweep wrote no curve.png")
        img = cv2.cvtColor(curve, cv2.COLOR_BGR2RGB)
    for r in result["rows"]:
        print(f"  baseline {r['baseline_m']:.3f} m: MAE {r['mae']:.4f} m, RMSE {r['rmse']:.4f} m")
    write_png(out / "baseline_sweep.png", np.asarray(img, np.uint8))


FIGURES: dict[str, Callable[..., None]] = {
    "pipeline": pipeline_figure,
    "getting_started": getting_started_figure,
    "patterns": patterns_figure,
    "occlusion": occlusion_figure,
    "sweep": sweep_figure,
}
NEEDS_FRAME = {"pipeline", "getting_started", "patterns"}


def main(argv: Sequence[str] | None = None) -> int:
    """Draw the figures named by ``--only`` (default: all) into ``--out``."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(Path(__file__).parent / "img"))
    p.add_argument("--only", default=",".join(FIGURES), help=f"comma-separated subset of {','.join(FIGURES)}")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = [n for n in args.only.split(",") if n]
    unknown = sorted(set(names) - set(FIGURES))
    if unknown:
        p.error(f"unknown figure(s) {unknown}; choose from {sorted(FIGURES)}")
    frame: Any = Frame() if NEEDS_FRAME & set(names) else None
    for name in names:
        FIGURES[name](frame, out) if name in NEEDS_FRAME else FIGURES[name](out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
