"""A plain, slow reference implementation of the virtual-pattern projector.

[`ReferenceProjector`][vpp4dc.projection.reference_projector.ReferenceProjector] follows the rules in the module documentation of
[`vpp4dc.projection.projector`][vpp4dc.projection.projector] one step at a time, with explicit Python loops over hints, taps and
target pixels, so that a reader can check each step against the paper's description. It is
the oracle of the property tests (``tests/test_projector_properties.py``: the fast
[`vpp4dc.projection.projector.VirtualPatternProjector`][vpp4dc.projection.projector.VirtualPatternProjector] must give the same
[`VirtualPair`][vpp4dc.projection.projector.VirtualPair]) and executable documentation. It is not meant for
production: its cost is that of a Python loop per tap and per target pixel.

Details that the prose leaves open and that this implementation pins down (the fast version
does the same):

* Weights are compared after quantisation to 20 fractional bits,
  ``q = round(w · 2**20)`` (round half to even); a tap with ``q == 0`` is not painted, nor is
  a tap outside the image. Ties of ``q`` go to the larger disparity, then to the larger hint
  index.
* The pattern's ``values`` is called once, with the winning taps ordered by patch offset
  ``k`` first and hint index second.
* Without ``splat``, the target column is ``round(x + P - d)`` (half to even) and the
  padding uses ``round(d - x)`` in place of ``d - x``.
* The width is rounded up to a multiple of ``divisor`` by adding columns on the *left* (so
  ``pad_left = Wp - W`` even when ``pad`` is False); the height by adding rows at the bottom.
* Without ``pad``, a painted pixel whose target position ``t = x + pad_left - d`` is
  negative is dropped: it is drawn neither in the target nor in the reference view.
* The occluded layer ``B`` is a single layer: all contributions of a target pixel that are
  not in the foreground, blended together over the fill colour with the same formula.
* A reference pixel is occluded when its heavier contribution (the floor column when
  ``β <= 0.5``, else the ceil column) is not in the foreground of its target pixel.
"""

from __future__ import annotations

import math
from collections import defaultdict

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError
from vpp4dc.geometry.hints import Hints
from vpp4dc.projection.pattern import Pattern, patch_offsets
from vpp4dc.projection.projector import VirtualPair
from vpp4dc.validation import round_up

WEIGHT_QUANTUM = 2**20  # weights are compared as round(w * 2**20), like the fast version


@attrs.frozen
class _Painted:
    """One painted reference pixel: where it is, its hint's disparity and its pattern value."""

    y: int
    x: int
    d: float
    value: tuple[float, ...]


@attrs.frozen
class _Contribution:
    """What one painted pixel splats into one target pixel."""

    source: int  # index into the list of painted pixels
    column: int  # target column it lands in
    d: float
    weight: float
    value: tuple[float, ...]


def _blend(contributions: list[_Contribution], below: list[float]) -> list[float]:
    """``F / max(w_F, 1) + (1 - min(w_F, 1)) · below`` per channel."""
    total = sum(c.weight for c in contributions)
    out = []
    for ch, under in enumerate(below):
        weighted = sum(c.weight * c.value[ch] for c in contributions)
        out.append(weighted / max(total, 1.0) + (1.0 - min(total, 1.0)) * under)
    return out


@attrs.frozen
class ReferenceProjector:
    """Reference (slow, readable) projector with the same fields as ``VirtualPatternProjector``.

    Attributes:
        fill: constant grey level 0..255 where nothing is painted.
        pad: extend the virtual field of view on the left.
        occlusion: handle occlusions (False blends all contributions).
        occlusion_margin: contributions within this many pixels of the nearest one in a
            target pixel count as the same surface.
        splat: weighted splatting (False rounds ``x - d`` to the nearest column).
    """

    fill: float = attrs.field(default=0.0, converter=float)
    pad: bool = True
    occlusion: bool = True
    occlusion_margin: float = attrs.field(default=1.0, converter=float)
    splat: bool = True

    def __attrs_post_init__(self) -> None:
        if not (0.0 <= self.fill <= 255.0):
            raise InputError(f"fill: must be a grey level in 0..255, got {self.fill!r}")
        if not np.isfinite(self.occlusion_margin) or self.occlusion_margin < 0:
            raise InputError(f"occlusion_margin: must be >= 0 px, got {self.occlusion_margin!r}")

    def project(
        self,
        hints: Hints,
        pattern: Pattern,
        image: NDArray[np.float32] | None,
        rng: np.random.Generator,
        *,
        divisor: int = 1,
    ) -> VirtualPair:
        """Paint ``pattern`` at ``hints`` (see [`vpp4dc.projection.projector.Projector.project`][vpp4dc.projection.projector.Projector.project])."""
        height, width = hints.shape
        if divisor < 1:
            raise InputError(f"divisor: must be >= 1, got {divisor}")
        if image is not None and tuple(image.shape[:2]) != (height, width):
            raise InputError(f"image has shape {image.shape[:2]} but the hints belong to {(height, width)}")
        channels = int(pattern.channels)
        painted = self._reference_pixels(hints, pattern, image, rng)
        pad_left, padded_height, padded_width = self._padding(painted, (height, width), divisor)
        target, landing = self._splat(painted, pad_left)
        right, coverage, in_front = self._target_view(target, (padded_height, padded_width), channels)
        left, left_mask, occluded = self._reference_view(painted, landing, in_front, right, pad_left)
        return VirtualPair(
            left=left,
            right=right,
            left_mask=left_mask,
            right_coverage=coverage,
            occluded=occluded,
            pad_left=int(pad_left),
            pad_bottom=int(padded_height - height),
            shape=(height, width),
        )

    def _reference_pixels(
        self, hints: Hints, pattern: Pattern, image: NDArray[np.float32] | None, rng: np.random.Generator
    ) -> list[_Painted]:
        """1. Reference view: every pixel goes to the tap with the highest weight
        (ties: larger disparity, then larger hint index)."""
        height, width = hints.shape
        size = int(pattern.patch_size)
        n = len(hints)
        taps = size * size
        weights = np.asarray(pattern.weights(hints, image))
        if weights.shape != (taps, n):
            raise InputError(f"pattern {pattern!r} returned weights of shape {weights.shape}, expected {(taps, n)}")
        hy = [int(v) for v in hints.y]
        hx = [int(v) for v in hints.x]
        hd = [float(v) for v in hints.disparity]
        dy, dx = patch_offsets(size)
        best: dict[tuple[int, int], tuple[tuple[int, float, int], int, int]] = {}
        for i in range(n):
            for k in range(taps):
                y, x = hy[i] + int(dy[k]), hx[i] + int(dx[k])
                if not (0 <= y < height and 0 <= x < width):
                    continue
                q = round(float(weights[k, i]) * WEIGHT_QUANTUM)
                if q <= 0:
                    continue
                key = (q, hd[i], i)
                if (y, x) not in best or key > best[(y, x)][0]:
                    best[(y, x)] = (key, i, k)
        winners = sorted((k, i) for _, i, k in best.values())  # offset-major, as the fast version
        win_hint = np.array([i for _, i in winners], dtype=np.int64)
        win_k = np.array([k for k, _ in winners], dtype=np.int64)
        values = np.asarray(pattern.values(hints, image, rng, win_hint, win_k), dtype=np.float32)
        channels = int(pattern.channels)
        if values.shape != (len(winners), channels):
            raise InputError(
                f"pattern {pattern!r} returned values of shape {values.shape}, expected {(len(winners), channels)}"
            )
        return [
            _Painted(
                y=hy[i] + int(dy[k]),
                x=hx[i] + int(dx[k]),
                d=hd[i],
                value=tuple(float(v) for v in values[j]),
            )
            for j, (k, i) in enumerate(winners)
        ]

    def _padding(self, painted: list[_Painted], shape: tuple[int, int], divisor: int) -> tuple[int, int, int]:
        """2. Left padding P = ceil(max(d - x)) (round(d - x) without splatting), then the
        width is rounded up to a multiple of the divisor on the left, the height at the bottom.

        Returns ``(pad_left, padded_height, padded_width)``.
        """
        height, width = shape
        pad_left = 0
        if self.pad and painted:
            if self.splat:
                need = max(p.d - p.x for p in painted)
            else:
                need = max(round(p.d - p.x) for p in painted)
            pad_left = max(0, math.ceil(need))
        padded_width = round_up(width + pad_left, divisor)
        return padded_width - width, round_up(height, divisor), padded_width

    def _splat(
        self, painted: list[_Painted], pad_left: int
    ) -> tuple[dict[tuple[int, int], list[_Contribution]], dict[int, tuple[int, float]]]:
        """3. Target view: each painted pixel lands at t = x + P - d and splats weights 1 - β and
        β to the columns floor(t) and floor(t) + 1.

        Returns the contributions per target pixel ``(y, column)`` and, per drawn painted
        pixel (in order), its ``(floor column, β)``.
        """
        target: dict[tuple[int, int], list[_Contribution]] = defaultdict(list)
        landing: dict[int, tuple[int, float]] = {}  # painted pixel -> (floor column, β)
        for j, p in enumerate(painted):
            t = (p.x + pad_left) - p.d
            if not self.pad and t < 0:
                continue  # left of the image: not drawn (in either view)
            if self.splat:
                col = math.floor(t)
                beta = t - col
            else:
                col = round(t)
                beta = 0.0
            target[(p.y, col)].append(_Contribution(j, col, p.d, 1.0 - beta, p.value))
            if beta > 0:
                target[(p.y, col + 1)].append(_Contribution(j, col + 1, p.d, beta, p.value))
            landing[j] = (col, beta)
        return target, landing

    def _target_view(
        self, target: dict[tuple[int, int], list[_Contribution]], padded: tuple[int, int], channels: int
    ) -> tuple[NDArray[np.float32], NDArray[np.float32], set[tuple[int, int]]]:
        """4. Occlusion: per target pixel, the front layer is what lies within the margin of the
        nearest contribution; the rest (blended over the fill colour) shows through where
        the front leaves the pixel uncovered.

        Returns the target view, its coverage and the ``(source, column)`` of the front contributions.
        """
        fill = [self.fill] * channels
        right = np.full((*padded, channels), self.fill, dtype=np.float32)
        coverage = np.zeros(padded, dtype=np.float32)
        in_front: set[tuple[int, int]] = set()  # (source, column) of the front contributions
        for (y, col), contributions in target.items():
            if self.occlusion:
                nearest = max(c.d for c in contributions)
                front = [c for c in contributions if c.d >= nearest - self.occlusion_margin]
                back = [c for c in contributions if c.d < nearest - self.occlusion_margin]
            else:
                front, back = contributions, []
            in_front.update((c.source, c.column) for c in front)
            behind = _blend(back, fill)
            right[y, col] = _blend(front, behind)
            coverage[y, col] = min(sum(c.weight for c in contributions), 1.0)
        return right, coverage, in_front

    def _reference_view(
        self,
        painted: list[_Painted],
        landing: dict[int, tuple[int, float]],
        in_front: set[tuple[int, int]],
        right: NDArray[np.float32],
        pad_left: int,
    ) -> tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.bool_]]:
        """5. Occluded reference pixels (heavier contribution not in front) show what the target
        shows at t; 6. everything else in the reference view keeps the fill colour.

        Returns the reference view, its mask of painted pixels and the occluded ones.
        """
        channels = right.shape[2]
        left = np.full(right.shape, self.fill, dtype=np.float32)
        left_mask = np.zeros(right.shape[:2], dtype=bool)
        occluded = np.zeros(right.shape[:2], dtype=bool)
        for j, (col, beta) in landing.items():
            p = painted[j]
            heavier_column = col if beta <= 0.5 else col + 1
            xp = p.x + pad_left
            left_mask[p.y, xp] = True
            if (j, heavier_column) in in_front:
                left[p.y, xp] = p.value
                continue
            occluded[p.y, xp] = True
            for ch in range(channels):
                shown = (1.0 - beta) * float(right[p.y, col, ch])
                if beta > 0:
                    shown += beta * float(right[p.y, col + 1, ch])
                left[p.y, xp, ch] = shown
        return left, left_mask, occluded
