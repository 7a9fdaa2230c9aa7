"""The virtual-pattern projector: paints a pattern coherently into a fictitious stereo pair.

Everything here works in the canonical orientation (target camera to the right, a hint at
column ``x`` with disparity ``d`` appears at ``x - d``); :class:`vpp4dc.rig.VirtualRig`
turns other rigs into this one.

What :class:`VirtualPatternProjector` does, step by step:

1. **Reference view.** The pattern's taps are painted around every hint. Where patches of
   different hints overlap, the tap with the highest weight wins (ties: nearer hint, then
   later hint in raster order). Each painted pixel takes the disparity of its hint.
2. **Left padding.** A painted pixel at column ``x`` lands at ``x - d`` in the target; when
   that is left of the image, both views are padded on the left by
   ``P = ceil(max(d - x))`` columns (then rounded up so the padded width is a multiple of
   the matcher's divisor; the height is padded at the bottom likewise). The matcher's
   output is cropped back with :meth:`VirtualPair.crop`.
3. **Target view, weighted splatting.** A painted pixel with value ``v`` lands at the real
   column ``t = x + P - d``; with ``c = floor(t)`` and ``β = t - c`` it contributes weight
   ``1 - β`` to column ``c`` and ``β`` to ``c + 1`` (the paper's splatting).
4. **Occlusion.** In each target pixel the nearest contribution (largest ``d``) defines the
   foreground; contributions within ``occlusion_margin`` px of it belong to the same surface
   and are blended, farther ones are occluded. The pixel's value is
   ``F / max(w_F, 1) + (1 - min(w_F, 1)) · B``, where ``F`` and ``w_F`` are the weighted sum
   and total weight of the foreground contributions and ``B`` is, recursively, the same
   blend of the occluded contributions over the fill colour. A farther hint therefore never
   overwrites a nearer one; it only shows where the nearer one leaves the pixel uncovered.
5. **Occluded hints re-project the foreground.** A painted reference pixel whose own target
   position is taken by a nearer surface gets, in the reference view, the value the target
   shows at ``x - d`` (linear interpolation of the two columns), so both views stay
   consistent and a matcher finds the occluded hint's true disparity there.
6. Pixels where nothing is painted keep the constant ``fill`` colour.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import attrs
import numpy as np
from numpy.typing import NDArray

from .errors import InputError
from .hints import Hints
from .pattern import Pattern, patch_offsets

_WEIGHT_BITS = 20
_RANK_BITS = 26


@attrs.frozen(eq=False)
class VirtualPair:
    """A virtual stereo pair in the canonical orientation, padded for the matcher.

    Attributes:
        left: ``(Hp, Wp, C)`` float32 0..255 reference view.
        right: ``(Hp, Wp, C)`` float32 0..255 target view.
        left_mask: ``(Hp, Wp)`` bool, pixels painted in the reference view.
        right_coverage: ``(Hp, Wp)`` float32 in [0, 1], splatted weight in the target view
            (foreground and occluded layers together, capped at 1).
        occluded: ``(Hp, Wp)`` bool, reference pixels that re-project a nearer hint's pattern.
        pad_left: columns added on the left.
        pad_bottom: rows added at the bottom.
        shape: ``(H, W)`` of the unpadded canonical image.
    """

    left: NDArray[np.float32]
    right: NDArray[np.float32]
    left_mask: NDArray[np.bool_]
    right_coverage: NDArray[np.float32]
    occluded: NDArray[np.bool_]
    pad_left: int
    pad_bottom: int
    shape: tuple[int, int]

    @property
    def padded_shape(self) -> tuple[int, int]:
        """``(Hp, Wp)``."""
        return (int(self.left.shape[0]), int(self.left.shape[1]))

    def crop(self, array: NDArray) -> NDArray:
        """Cut an ``(Hp, Wp, ...)`` array (e.g. the matcher's disparity) back to ``(H, W, ...)``."""
        h, w = self.shape
        if tuple(array.shape[:2]) != self.padded_shape:
            raise InputError(f"crop: expected an array of shape {self.padded_shape}, got {array.shape[:2]}")
        return array[:h, self.pad_left : self.pad_left + w]

    def pad(self, array: NDArray, *, mode: str = "edge") -> NDArray:
        """Pad an ``(H, W, ...)`` array like the pair (e.g. the RGB context), ``np.pad`` mode."""
        h, w = self.shape
        if tuple(array.shape[:2]) != (h, w):
            raise InputError(f"pad: expected an array of shape {(h, w)}, got {array.shape[:2]}")
        widths = [(0, self.pad_bottom), (self.pad_left, 0)] + [(0, 0)] * (array.ndim - 2)
        return np.pad(array, widths, mode=mode)


@runtime_checkable
class Projector(Protocol):
    """Turns hints and a pattern into a virtual stereo pair."""

    def project(
        self,
        hints: Hints,
        pattern: Pattern,
        image: NDArray[np.float32] | None,
        rng: np.random.Generator,
        *,
        divisor: int = 1,
    ) -> VirtualPair:
        """Paint ``pattern`` at ``hints``.

        Args:
            hints: canonical-orientation hints of an ``(H, W)`` image.
            pattern: what to paint.
            image: ``(H, W, 3)`` float32 0..255 real image (canonical orientation) or None.
            rng: seeded generator for random patterns.
            divisor: pad height and width to multiples of this.
        """
        ...


def _round_up(value: int, divisor: int) -> int:
    return int(math.ceil(value / divisor) * divisor)


def _over(
    wsum: NDArray[np.float64], acc: NDArray[np.float64], below: NDArray[np.float64] | None
) -> NDArray[np.float64]:
    """``acc / max(wsum, 1) + (1 - min(wsum, 1)) * below`` (in place on ``acc``; None = black)."""
    acc /= np.maximum(wsum, 1.0)[:, None]
    if below is not None:
        acc += below * (1.0 - np.minimum(wsum, 1.0))[:, None]
    return acc


@attrs.frozen
class VirtualPatternProjector:
    """The VPP projector (see the module documentation for the exact rules).

    Attributes:
        fill: constant grey level 0..255 where nothing is painted (default black).
        pad: extend the virtual field of view on the left (and crop the output back).
        occlusion: handle occlusions (False blends all contributions, for ablations).
        occlusion_margin: contributions within this many pixels of the nearest one in a
            target pixel count as the same surface.
        splat: weighted splatting of real-valued disparities (False rounds ``x - d`` to the
            nearest column).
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
        h, w = hints.shape
        if divisor < 1:
            raise InputError(f"divisor: must be >= 1, got {divisor}")
        if image is not None and tuple(image.shape[:2]) != (h, w):
            raise InputError(f"image has shape {image.shape[:2]} but the hints belong to {(h, w)}")
        channels = int(pattern.channels)
        ps = int(pattern.patch_size)
        n = len(hints)
        p2 = ps * ps
        weights = np.asarray(pattern.weights(hints, image))
        if weights.shape != (p2, n):
            raise InputError(f"pattern {pattern!r} returned weights of shape {weights.shape}, expected {(p2, n)}")

        # 1. reference view: the highest-weight tap wins every pixel. Indices live on a grid
        #    padded by the patch radius, so taps outside the image need no clipping; taps of
        #    one patch offset never collide (hints sit on distinct pixels), so resolving one
        #    offset at a time with plain fancy indexing is exact and deterministic.
        r = ps // 2
        wr = w + 2 * r
        dy, dx = patch_offsets(ps)
        hy, hx = hints.y.astype(np.int64), hints.x.astype(np.int64)
        base = (hy + r) * wr + (hx + r)
        flat = (dy.astype(np.int64) * wr + dx)[:, None] + base[None, :]
        order = np.lexsort((np.arange(n), hints.disparity))
        rank = np.empty(n, dtype=np.int64)
        rank[order] = np.arange(n, dtype=np.int64)
        shared = weights.ndim == 2 and weights.strides[1] == 0  # same weights for every hint
        if shared:
            qw = np.rint(weights[:, 0].astype(np.float64) * (1 << _WEIGHT_BITS)).astype(np.int64)
            key = (qw[:, None] << _RANK_BITS) | rank[None, :]
            valid = np.broadcast_to((qw > 0)[:, None], (p2, n)).copy()
        else:
            qw = np.rint(weights.astype(np.float64) * (1 << _WEIGHT_BITS)).astype(np.int64)
            valid = qw > 0
            key = (qw << _RANK_BITS) | rank[None, :]
        # taps outside the image: only hints closer than r to the border have any
        border = np.flatnonzero((hy < r) | (hy >= h - r) | (hx < r) | (hx >= w - r))
        if border.size:
            by, bx = hy[border][None, :] + dy[:, None], hx[border][None, :] + dx[:, None]
            valid[:, border] &= (by >= 0) & (by < h) & (bx >= 0) & (bx < w)
        key[~valid] = -1
        best = np.full((h + 2 * r) * wr, -1, dtype=np.int64)
        for k in range(p2):
            col = flat[k]
            best[col] = np.maximum(best[col], key[k])
        win = best[flat] == key
        win &= valid
        wk, whint = np.nonzero(win)
        py = hy[whint] + dy[wk]
        px = hx[whint] + dx[wk]
        pd = hints.disparity[whint]
        pv = np.asarray(pattern.values(hints, image, rng, whint, wk.astype(np.int64)), dtype=np.float32)
        if pv.shape != (whint.size, channels):
            raise InputError(f"pattern {pattern!r} returned values of shape {pv.shape}, expected {(whint.size, channels)}")

        # 2. padding
        pad_left = 0
        if self.pad and pd.size:
            need = (pd - px) if self.splat else np.rint(pd - px)
            pad_left = max(0, int(math.ceil(float(np.max(need)) - 1e-9)))
        wp = _round_up(w + pad_left, divisor)
        pad_left = wp - w
        hp = _round_up(h, divisor)
        size = hp * wp

        # 3. target view: splat every painted reference pixel at t = x + P - d
        t = (px + pad_left) - pd
        if not self.pad:  # pixels whose target position is left of the image are not drawn
            keep = t >= 0
            py, px, pd, pv, t = py[keep], px[keep], pd[keep], pv[keep], t[keep]
        m = pd.size
        if self.splat:
            c0 = np.floor(t).astype(np.int64)
            beta = t - c0
        else:
            c0 = np.rint(t).astype(np.int64)
            beta = np.zeros(m)
        t0 = py * wp + c0
        # compact ids of the touched target pixels: per-pixel work follows the hints, not the area
        mark = np.zeros(size + 1, dtype=bool)
        mark[t0] = True
        mark[t0[beta > 0] + 1] = True
        touched = np.flatnonzero(mark)
        lookup = np.zeros(size + 1, dtype=np.int64)
        lookup[touched] = np.arange(touched.size)
        cid0 = lookup[t0]
        cid1 = lookup[t0 + 1]  # 0 (any pixel) where beta == 0: those carry weight 0
        w0, w1 = 1.0 - beta, beta
        nt = touched.size
        values = np.ascontiguousarray(pv.T, dtype=np.float64)  # (C, M)

        front0 = front1 = None
        if self.occlusion and m:
            dmax = np.full(nt, -np.inf)
            np.maximum.at(dmax, cid0, pd)
            spl = beta > 0
            np.maximum.at(dmax, cid1[spl], pd[spl])
            front0 = pd >= dmax[cid0] - self.occlusion_margin
            front1 = (pd >= dmax[cid1] - self.occlusion_margin) | ~spl
            if front0.all() and front1.all():
                front0 = front1 = None

        def layer(i0: NDArray[np.int64] | None, i1: NDArray[np.int64] | None) -> tuple[NDArray, NDArray]:
            """Sums over the contributions ``i0`` (floor columns) and ``i1`` (ceil columns)."""
            c0_, c1_ = (cid0, cid1) if i0 is None else (cid0[i0], cid1[i1])
            a0, a1 = (w0, w1) if i0 is None else (w0[i0], w1[i1])
            v0, v1 = (values, values) if i0 is None else (values[:, i0], values[:, i1])
            wsum = np.bincount(c0_, a0, nt) + np.bincount(c1_, a1, nt)
            acc = np.empty((nt, channels), dtype=np.float64)
            for c in range(channels):
                acc[:, c] = np.bincount(c0_, a0 * v0[c], nt) + np.bincount(c1_, a1 * v1[c], nt)
            return wsum, acc

        if front0 is not None:
            below = np.full((nt, channels), self.fill, dtype=np.float64)
            wsum_b, acc_b = layer(np.flatnonzero(~front0), np.flatnonzero(~front1))
            below = _over(wsum_b, acc_b, below)
            wsum_f, acc_f = layer(np.flatnonzero(front0), np.flatnonzero(front1))
            total = wsum_f + wsum_b
            out = _over(wsum_f, acc_f, below)
        else:
            wsum_f, acc_f = layer(None, None)
            total = wsum_f
            out = _over(wsum_f, acc_f, None if self.fill == 0 else np.full((nt, channels), self.fill))
        right = np.full((hp, wp, channels), self.fill, dtype=np.float32)
        right.reshape(-1, channels)[touched] = out
        coverage = np.zeros(size + 1, dtype=np.float32)
        coverage[touched] = np.minimum(total, 1.0)
        coverage = coverage[:size].reshape(hp, wp)

        # 5. occluded reference pixels re-project what the target shows at x - d
        left = np.full((hp, wp, channels), self.fill, dtype=np.float32)
        left_mask = np.zeros((hp, wp), dtype=bool)
        occluded = np.zeros((hp, wp), dtype=bool)
        lidx = py * wp + px + pad_left
        lv = pv
        if front0 is not None:
            occ = np.where(beta <= 0.5, ~front0, ~front1)
            if occ.any():
                lv = pv.copy()
                rflat = right.reshape(-1, channels)
                ob = beta[occ].astype(np.float32)[:, None]
                lv[occ] = (1.0 - ob) * rflat[t0[occ]] + ob * rflat[np.minimum(t0[occ] + 1, size - 1)]
                occluded.ravel()[lidx[occ]] = True
        left.reshape(-1, channels)[lidx] = lv
        left_mask.ravel()[lidx] = True
        return VirtualPair(
            left=left,
            right=right,
            left_mask=left_mask,
            right_coverage=coverage,
            occluded=occluded,
            pad_left=int(pad_left),
            pad_bottom=int(hp - h),
            shape=(h, w),
        )
