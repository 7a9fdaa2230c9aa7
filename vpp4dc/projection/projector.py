"""The virtual-pattern projector: paints a pattern coherently into a fictitious stereo pair.

Everything here works in the canonical orientation (target camera to the right, a hint at
column ``x`` with disparity ``d`` appears at ``x - d``); [`vpp4dc.geometry.rig.VirtualRig`][vpp4dc.geometry.rig.VirtualRig]
turns other rigs into this one.

What [`VirtualPatternProjector`][vpp4dc.projection.projector.VirtualPatternProjector] does, step by step:

1. **Reference view.** The pattern's taps are painted around every hint. Where patches of
   different hints overlap, the tap with the highest weight wins (weights compared after
   rounding to multiples of 2⁻²⁰, so weights below 2⁻²¹ count as unpainted; ties: nearer
   hint, then the hint later in the hint list, which is raster order for hints made from a
   map). Each painted pixel takes the disparity of its hint.
2. **Left padding.** A painted pixel at column ``x`` lands at ``x - d`` in the target; when
   that is left of the image, both views are padded on the left by
   ``P = ceil(max(d - x))`` columns (then rounded up so the padded width is a multiple of
   the matcher's divisor; the height is padded at the bottom likewise). The matcher's
   output is cropped back with [`VirtualPair.crop`][vpp4dc.projection.projector.VirtualPair.crop]. With ``pad=False``, painted pixels
   whose target position falls left of the image are painted in neither view.
3. **Target view, weighted splatting.** A painted pixel with value ``v`` lands at the real
   column ``t = x + P - d``; with ``c = floor(t)`` and ``β = t - c`` it contributes weight
   ``1 - β`` to column ``c`` and ``β`` to ``c + 1`` (the paper's splatting).
4. **Occlusion.** In each target pixel the nearest contribution (largest ``d``) defines the
   foreground; contributions within ``occlusion_margin`` px of it belong to the same surface
   and are blended, farther ones are occluded. The pixel's value is
   ``F / max(w_F, 1) + (1 - min(w_F, 1)) · B``, where ``F`` and ``w_F`` are the weighted sum
   and total weight of the foreground contributions and ``B`` is the same blend of all the
   occluded contributions, taken as one layer, over the fill colour. A farther hint therefore never
   overwrites a nearer one; it only shows where the nearer one leaves the pixel uncovered.
5. **Occluded hints re-project the foreground.** A painted reference pixel whose own target
   position is taken by a nearer surface gets, in the reference view, the value the target
   shows at ``x - d`` (linear interpolation of the two columns), so both views stay
   consistent and a matcher finds the occluded hint's true disparity there.
6. Pixels where nothing is painted keep the constant ``fill`` colour.

The steps are separate functions, in order: [`winning_taps`][vpp4dc.projection.projector.winning_taps] (step 1, the winners),
[`painted_taps`][vpp4dc.projection.projector.painted_taps] (their positions and pattern values), [`pair_padding`][vpp4dc.projection.projector.pair_padding] (step 2) and
[`VirtualPatternProjector.render`][vpp4dc.projection.projector.VirtualPatternProjector.render] (steps 3 to 6). Each backend choice sits inside one step:
the winners and the rendering have a compiled and a numpy implementation; the numpy rendering
is itself split into [`splat_contributions`][vpp4dc.projection.projector.splat_contributions] (step 3), [`foreground_masks`][vpp4dc.projection.projector.foreground_masks] (step 4)
and the blending and re-projection helpers.

Implementation: the cost follows the number of hints, not the image area. Every stage works
on the list of painted taps (one per painted reference pixel) and on compact ids of the
target pixels they reach; the scratch grids cover only the hints' bounding box or band of
rows. What remains per pixel is writing the output planes (one block) and, for the
adaptive pattern, the grey levels of the rows the patches reach. Two backends implement it: ``"numpy"`` (vectorised, in this module)
and ``"native"`` (compiled loops in ``vpp4dc/projection/_kernels.c``, built at install time when a C
compiler is present; ``"auto"``, the default, uses it when built). They give bit-identical
pairs: the same winners in the same order, and every target pixel's float64 sums added in
the same order (floor columns in contribution order, then ceil columns, then the two added;
the foreground and the occluded layer apart). The native backend renders the pair row by
row (a target pixel only receives contributions from its own row), with per-column
accumulators that stay in cache, and shares the rows out to helper threads (as it does the
patterns' per-offset and per-tap loops; `VirtualPatternProjector.threads`,
[`vpp4dc.projection.threads`][vpp4dc.projection.threads]): the pair does not depend on how many. Both agree with [`ReferenceProjector`][vpp4dc.projection.reference_projector.ReferenceProjector]
within 1e-4. Whichever backend renders, the steps around the render (the tap positions in
[`painted_taps`][vpp4dc.projection.projector.painted_taps], [`pair_padding`][vpp4dc.projection.projector.pair_padding], and the patterns' weights and random values) run
compiled helpers of the same module when it is built, with exactly the values of their numpy
code. ``benchmarks/bench_projector.py`` and ``bench_projector_targets.py`` measure the cost.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, cast, runtime_checkable

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError
from vpp4dc.geometry.hints import Hints
from vpp4dc.projection.pattern import Pattern, patch_offsets
from vpp4dc.projection.threads import thread_cap, worker_threads
from vpp4dc.validation import round_up

try:  # the compiled loops (vpp4dc/projection/_kernels.c), built at install time when a C compiler is there
    from vpp4dc.projection import _kernels
except ImportError:  # pragma: no cover - pure-python installs
    _kernels = None  # type: ignore[assignment]

_BACKENDS = ("auto", "native", "numpy")

_WEIGHT_BITS = 20
_RANK_BITS = 26
_CHUNK = 1 << 16  # contributions per chunk of the per-contribution temporaries

#: Largest virtual pair (``Hp * Wp`` pixels) :class:`VirtualPatternProjector` builds; a larger
#: one (e.g. from a hint at 1 mm, i.e. a disparity of ~10^5 px) raises InputError instead of
#: exhausting memory.
MAX_PAIR_PIXELS: int = 1 << 27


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
        return np.pad(array, widths, mode=cast(Any, mode))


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


def _check_pair_size(h: int, w: int, divisor: int, disparity: NDArray[np.float64]) -> None:
    """Raise InputError when an ``(h, w)`` pair padded to ``divisor`` exceeds `MAX_PAIR_PIXELS`."""
    hp, wp = round_up(h, divisor), round_up(w, divisor)
    if hp * wp > MAX_PAIR_PIXELS:
        dmax = float(np.max(disparity)) if disparity.size else 0.0
        raise InputError(
            f"hints: disparities up to {dmax:.6g} px need {wp} columns (with the left padding), a {hp}x{wp} "
            f"virtual pair, more than MAX_PAIR_PIXELS = {MAX_PAIR_PIXELS}; depth in the wrong units, or a far too "
            "large baseline? (Pipeline.complete drops hints beyond the matcher's range)"
        )


def _over(
    wsum: NDArray[np.float64], acc: list[NDArray[np.float64]], below: list[NDArray[np.float64]] | float | None
) -> list[NDArray[np.float64]]:
    """``acc / max(wsum, 1) + (1 - min(wsum, 1)) * below`` per channel, in place on ``acc``.

    ``below`` is one array per channel, a constant, or None (black).
    """
    norm = np.maximum(wsum, 1.0)
    if below is None:
        for a in acc:
            a /= norm
        return acc
    uncovered = 1.0 - np.minimum(wsum, 1.0)
    for c, a in enumerate(acc):
        a /= norm
        a += (below if isinstance(below, (int, float)) else below[c]) * uncovered
    return acc


def _stable_rank(disparity: NDArray[np.float64]) -> NDArray[np.int64]:
    """Position of each hint in the order (disparity, index), i.e. the inverse of a stable argsort.

    A plain (fast, unstable) argsort suffices when all disparities differ; equal ones are put
    back in index order by sorting ``(group << 32) | index`` keys.
    """
    n = disparity.size
    order = np.argsort(disparity)
    if n > 1:
        ds = disparity[order]
        new = ds[1:] != ds[:-1]
        if not new.all():
            group = np.zeros(n, dtype=np.int64)
            np.cumsum(new, out=group[1:])
            order = np.sort((group << 32) | order) & 0xFFFFFFFF
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n, dtype=np.int64)
    return rank


# --------------------------------------------------------------------------- step 1: the winning taps


@attrs.frozen(eq=False)
class _WinnerGrid:
    """The scratch grid of `_reference_winners` and where each tap of each hint falls on it.

    The grid covers the hints' bounding box padded by the patch radius ``r``, ``gh`` rows of
    ``wr`` cells; tap ``k`` of hint ``i`` is cell ``corner[i] + shift[k]``. ``border`` lists
    the hints closer than ``r`` to the image border and ``inside`` ``(P², len(border))`` says
    which of their taps fall inside the image (None when there are no such hints).
    """

    size: int
    corner: NDArray[np.int64]
    shift: NDArray[np.int64]
    rank: NDArray[np.int64]
    border: NDArray[np.int64]
    inside: NDArray[np.bool_] | None


def _winner_grid(hints: Hints, patch_size: int) -> _WinnerGrid:
    """Lay out the grid of `_reference_winners` for ``len(hints) >= 1`` hints."""
    h, w = hints.shape
    r = patch_size // 2
    dy, dx = patch_offsets(patch_size)
    hy, hx = hints.y.astype(np.int64), hints.x.astype(np.int64)
    y0, x0 = int(hy.min()), int(hx.min())
    gh, wr = int(hy.max()) - y0 + 1 + 2 * r, int(hx.max()) - x0 + 1 + 2 * r
    shift = (dy.astype(np.int64) + r) * wr + (dx + r)
    corner = (hy - y0) * wr + (hx - x0)
    # only hints closer than r to the border have taps outside the image
    border = np.flatnonzero((hy < r) | (hy >= h - r) | (hx < r) | (hx >= w - r))
    inside = None
    if border.size:
        by, bx = hy[border][None, :] + dy[:, None], hx[border][None, :] + dx[:, None]
        inside = (by >= 0) & (by < h) & (bx >= 0) & (bx < w)  # (p2, n_border)
    return _WinnerGrid(gh * wr, corner, shift, _stable_rank(hints.disparity), border, inside)


def _shared_winners(grid: _WinnerGrid, qk: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """`_reference_winners` when every hint has the same quantised weights ``qk`` ``(P²,)``.

    One quantised weight per offset and every hint a candidate, as a ``(K, n)`` array of the
    K offsets that paint at all. Only the order of the keys matters, so the weight is replaced
    by its rank among the K weights: the keys then fit int32 (half the memory traffic of int64).
    """
    empty = np.zeros(0, dtype=np.int64)
    ks = np.flatnonzero(qk > 0)
    if not ks.size:
        return empty, empty
    n = grid.rank.size
    level = np.searchsorted(np.unique(qk[ks]), qk[ks]) + 1
    bits = max(int(n - 1).bit_length(), 1)
    ktype: Any = np.int32 if int(level.max()) < (1 << (31 - bits)) else np.int64
    key = (level.astype(ktype) << bits)[:, None] | grid.rank.astype(ktype)[None, :]
    if grid.inside is not None:  # taps outside the image get key -1: they never win
        kb = key[:, grid.border]
        kb[~grid.inside[ks]] = -1
        key[:, grid.border] = kb
    # One offset at a time: its taps sit on distinct pixels (so do the hints), so a
    # gather-max-scatter is an exact scatter-max, and tap k of every hint is the grid
    # shifted by shift[k] at the corners: no per-tap index arrays.
    corner, shift = grid.corner, grid.shift
    best = np.zeros(grid.size, dtype=ktype)  # every real key is > 0
    for j, k in enumerate(ks):
        cells = best[shift[k] :]
        cur = cells[corner]
        np.maximum(cur, key[j], out=cur)
        cells[corner] = cur
    whint = [np.flatnonzero(best[shift[k] :][corner] == key[j]) for j, k in enumerate(ks)]
    return np.concatenate(whint), np.repeat(ks, [a.size for a in whint])


def _per_tap_winners(grid: _WinnerGrid, weights: NDArray) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """`_reference_winners` for per-tap ``(P², n)`` weights.

    A tap is a candidate when its quantised weight ``rint(w * 2**20)`` is > 0, i.e.
    ``w > 2**-21`` (scaling by a power of two is exact, so ``rint(w * 2**20)`` is exact in the
    weights' own precision too: float32 weights need no float64 copy). Candidates are listed
    as flat ids ``k * n + hint``, offset-major like ``np.nonzero``.
    """
    p2, n = weights.shape
    q = weights if weights.dtype in (np.float32, np.float64) else weights.astype(np.float64)
    valid = q > 2.0 ** -(_WEIGHT_BITS + 1)
    if grid.inside is not None:
        valid[:, grid.border] &= grid.inside
    vid = np.flatnonzero(valid)
    kv = np.repeat(np.arange(p2, dtype=np.int64), np.count_nonzero(valid, axis=1))
    del valid
    hv = vid - kv * n
    qw = np.take(q, vid)
    del vid
    qw *= float(1 << _WEIGHT_BITS)
    np.rint(qw, out=qw)
    key = qw.astype(np.int64)
    del qw
    key <<= _RANK_BITS
    key |= np.take(grid.rank, hv)
    index = np.take(grid.corner, hv)
    index += np.take(grid.shift, kv)
    best = np.zeros(grid.size, dtype=np.int64)  # every real key is > 0
    np.maximum.at(best, index, key)
    win = np.flatnonzero(np.take(best, index) == key)
    return np.take(hv, win), np.take(kv, win)


def _reference_winners(
    hints: Hints, weights: NDArray, patch_size: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The taps that win their reference pixel, as ``(hint, k)`` arrays in the order (k, hint).

    Every candidate tap gets the integer key ``(quantised weight << _RANK_BITS) | rank``
    (rank: position of its hint in the order (disparity, index)), so the highest key is the
    highest weight, then the nearer hint, then the later one. Keys are scatter-maxed on a grid
    covering the hints' bounding box padded by the patch radius (taps outside the image land
    in the padding, away from the image pixels) and a tap wins where its key is the maximum.
    Keys are unique per pixel, so every painted pixel has exactly one winner.

    Args:
        hints: the ``n`` hints.
        weights: ``(P², n)`` tap weights (a broadcast ``(P², 1)`` column when shared).
        patch_size: ``P``.
    """
    if len(hints) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    grid = _winner_grid(hints, patch_size)
    if weights.strides[1] == 0:  # the same weights for every hint (plain square patches)
        qk = np.rint(weights[:, 0].astype(np.float64) * (1 << _WEIGHT_BITS)).astype(np.int64)
        return _shared_winners(grid, qk)
    return _per_tap_winners(grid, weights)


def _native_winners(hints: Hints, weights: NDArray, patch_size: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """`_reference_winners` in the compiled loops (the same keys, the same order)."""
    h, w = hints.shape
    n = len(hints)
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    shared = weights.strides[1] == 0
    wts = weights[:, 0] if shared else weights
    if wts.dtype not in (np.float32, np.float64):
        wts = wts.astype(np.float64)
    wts = np.ascontiguousarray(wts)
    whint, wk = _kernels.winners(  # (exactly their size: no 25 N-entry arrays to allocate)
        np.ascontiguousarray(hints.y, dtype=np.int32), np.ascontiguousarray(hints.x, dtype=np.int32),
        np.ascontiguousarray(hints.disparity, dtype=np.float64), wts, wts.dtype.itemsize, int(shared),
        int(patch_size), int(h), int(w),
    )
    return np.frombuffer(whint, dtype=np.int64), np.frombuffer(wk, dtype=np.int64)


def winning_taps(
    hints: Hints, weights: NDArray, patch_size: int, *, native: bool
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Step 1a: the taps that win their reference pixel, as ``(hint, k)`` arrays in the order (k, hint).

    The rule (highest quantised weight, then the nearer hint, then the later one) is in the
    module documentation; ``native`` picks the compiled loops (patches up to 9 px) or numpy.
    Both give the same arrays.

    Args:
        hints: the ``n`` hints of an ``(H, W)`` image.
        weights: ``(P², n)`` tap weights from [`Pattern.weights`][vpp4dc.projection.pattern.Pattern.weights].
        patch_size: ``P``.
        native: use the compiled loops (they must be built).

    Returns:
        ``(hint, k)``: int64 arrays of equal length, one entry per painted reference pixel.
    """
    if native and patch_size <= 9:
        return _native_winners(hints, weights, patch_size)
    return _reference_winners(hints, weights, patch_size)


@attrs.frozen(eq=False)
class PaintedTaps:
    """The painted reference pixels, one per winning tap, in the order (k, hint).

    Attributes:
        y: ``(M,)`` int32 row of each painted pixel.
        x: ``(M,)`` int32 column (unpadded).
        disparity: ``(M,)`` float64 disparity of its hint, px.
        values: ``(M, C)`` float32 0..255 pattern value.
        hint: ``(M,)`` int64 index of its hint.
    """

    y: NDArray[np.int32]
    x: NDArray[np.int32]
    disparity: NDArray[np.float64]
    values: NDArray[np.float32]
    hint: NDArray[np.int64]


def painted_taps(
    hints: Hints,
    pattern: Pattern,
    image: NDArray[np.float32] | None,
    rng: np.random.Generator,
    whint: NDArray[np.int64],
    wk: NDArray[np.int64],
) -> PaintedTaps:
    """Step 1b: positions, disparities and pattern values of the winning taps ``(whint, wk)``.

    Raises:
        InputError: the pattern's values are not ``(M, C)``.
    """
    ps = int(pattern.patch_size)
    m = len(whint)
    py, px, pd = np.empty(m, dtype=np.int32), np.empty(m, dtype=np.int32), np.empty(m)
    if _kernels is None or ps not in (1, 3, 5, 7, 9) or not _kernels.tap_positions(  # (False: an index out of range)
        hints.y, hints.x, hints.disparity, np.ascontiguousarray(whint, dtype=np.int64),
        np.ascontiguousarray(wk, dtype=np.int64), ps, py, px, pd, worker_threads(m),
    ):
        dy, dx = patch_offsets(ps)
        py = np.take(hints.y, whint)  # int32, like the hints
        py += np.take(dy, wk)
        px = np.take(hints.x, whint)
        px += np.take(dx, wk)
        pd = np.take(hints.disparity, whint)
    pv = np.asarray(pattern.values(hints, image, rng, whint, wk), dtype=np.float32)
    channels = int(pattern.channels)
    if pv.shape != (whint.size, channels):
        raise InputError(f"pattern {pattern!r} returned values of shape {pv.shape}, expected {(whint.size, channels)}")
    return PaintedTaps(py, px, pd, pv, whint)


# --------------------------------------------------------------------------- step 2: padding


def pair_padding(
    taps: PaintedTaps, shape: tuple[int, int], divisor: int, *, pad: bool, splat: bool
) -> tuple[int, int, int]:
    """Step 2: ``(pad_left, Hp, Wp)`` of the virtual pair (the rule is in the module documentation).

    Args:
        taps: the painted reference pixels.
        shape: ``(H, W)`` of the unpadded canonical image.
        divisor: ``Hp`` and ``Wp`` are multiples of it (>= 1).
        pad: extend the field of view on the left so that no painted pixel is lost.
        splat: real-valued target columns (else ``x - d`` is rounded).

    Raises:
        InputError: the pair would exceed `MAX_PAIR_PIXELS`.
    """
    h, w = shape
    pd, px = taps.disparity, taps.x
    pad_left = 0
    if pad and pd.size:
        # (one compiled pass each for the usual arrays: the same float64 terms as numpy's)
        native = (_kernels is not None and px.dtype == np.int32 and pd.dtype == np.float64 and px.ndim == pd.ndim == 1
                  and px.size == pd.size and px.flags.c_contiguous and pd.flags.c_contiguous)
        if native:
            most = _kernels.padding_extreme(px, pd, 0 if splat else 1, 0)
        else:
            most = float(np.max((pd - px) if splat else np.rint(pd - px)))
        pad_left = max(0, int(math.ceil(most)))
        _check_pair_size(h, w + pad_left + 1, divisor, pd)  # before px + pad_left can overflow int32
        if splat:  # rounding of d - x
            least = _kernels.padding_extreme(px, pd, 2, pad_left) if native else float(np.min((px + pad_left) - pd))
            if least < 0:
                pad_left += 1
    wp = round_up(w + pad_left, divisor)
    hp = round_up(h, divisor)
    _check_pair_size(hp, wp, 1, pd)
    return wp - w, hp, wp


# --------------------------------------------------------------------------- steps 3-5 in numpy


@attrs.define(eq=False)
class Splat:
    """The contributions of the painted pixels to the target view (numpy backend, step 3).

    ``m`` contributions (the painted pixels kept); ``lidx`` their reference pixel ids in the
    padded pair; ``d``, ``v`` their disparity and value; ``beta`` the weight of the ceil
    column (``t - floor(t)``; 0 without splatting); ``t0`` the flat id of the floor column;
    ``spl`` where ``beta > 0``. ``touched`` are the flat ids of the target pixels reached and
    ``cid0`` / ``cid1`` the compact ids (into ``touched``) of each contribution's floor /
    ceil column (``cid1`` None: no contribution reaches a ceil column).
    """

    lidx: NDArray[np.integer]
    d: NDArray[np.float64]
    v: NDArray[np.float32]
    beta: NDArray[np.float64]
    t0: NDArray[np.integer]
    spl: NDArray[np.bool_]
    n_spl: int
    touched: NDArray[np.integer]
    cid0: NDArray[np.integer]
    cid1: NDArray[np.integer] | None


def splat_contributions(
    taps: PaintedTaps, pad_left: int, wp: int, size: int, rows: tuple[int, int], *, pad: bool, splat: bool
) -> Splat:
    """Step 3: splat every painted reference pixel at ``t = x + P - d`` (numpy backend).

    ``rows`` is ``(first, last)`` row the patches reach; ``size`` is ``Hp · Wp``.
    """
    itype: Any = np.int32 if size < 2**31 - 1 else np.int64  # flat pixel ids (int32: half the memory)
    py, px, pd, pv = taps.y, taps.x, taps.disparity, taps.values
    t = (px + pad_left) - pd
    if not pad:  # pixels whose target position is left of the image are not drawn
        keep = t >= 0
        py, px, pd, pv, t = py[keep], px[keep], pd[keep], pv[keep], t[keep]
    m = pd.size
    lidx = py.astype(itype) * wp  # reference pixel ids
    lidx += px
    lidx += pad_left
    c0 = np.floor(t) if splat else np.rint(t)
    beta = np.subtract(t, c0, out=t) if splat else np.zeros(m)  # (t - floor(t), in place)
    del t
    t0 = py.astype(itype) * wp  # floor column ids
    t0 += c0.astype(itype)
    del c0, py, px
    spl = beta > 0  # contributions that also reach the next column
    n_spl = int(np.count_nonzero(spl))
    # ceil column where beta > 0; elsewhere the floor column again (weight 0 there)
    t1 = t0 + spl if n_spl else None
    touched, cid0, cid1 = _compact_ids(t0, t1, wp, size, rows, itype)
    return Splat(lidx, pd, pv, beta, t0, spl, n_spl, touched, cid0, cid1)


def _compact_ids(
    t0: NDArray[np.integer], t1: NDArray[np.integer] | None, wp: int, size: int, rows: tuple[int, int], itype: Any
) -> tuple[NDArray[np.integer], NDArray[np.integer], NDArray[np.integer] | None]:
    """``(touched, cid0, cid1)``: the target pixels reached and the compact ids of ``t0`` / ``t1``.

    Compact ids make the sums cost per contribution rather than per image pixel. The marks
    cover the band of rows the patches reach (ids relative to ``lo``), from one row above: a
    position ``x - d`` just below 0 (within the padding tolerance) puts the floor column at
    -1, i.e. the last pixel of the row above. In row 0 that is id -1: then the marks cover the
    whole image plus a spare last slot (id ``size``) for it.
    """
    if t0.size and int(t0.min()) >= 0:
        lo = max(rows[0] - 1, 0) * wp
        hi = (rows[1] + 1) * wp
    else:
        lo, hi = 0, size

    def band(ids: NDArray) -> NDArray:
        return ids - lo if lo else ids

    mark = np.zeros(hi - lo + 1, dtype=bool)
    mark[band(t0)] = True
    if t1 is not None:
        mark[band(t1)] = True
    touched = np.flatnonzero(mark).astype(itype)
    del mark
    lookup = np.empty(hi - lo + 1, dtype=itype)  # only touched entries are ever read
    lookup[touched] = np.arange(touched.size, dtype=itype)
    if lo:
        touched += lo
    return touched, lookup[band(t0)], None if t1 is None else lookup[band(t1)]


def _chunks(m: int) -> list[tuple[slice, NDArray[np.float64]]]:
    """Slices of ``_CHUNK`` contributions, each with a float64 buffer of its length (one shared block).

    Per-contribution temporaries go chunk by chunk, in contribution order (so every sum adds
    the same terms in the same order), and stay small and in cache.
    """
    buffer = np.empty(min(m, _CHUNK))
    return [(slice(s, min(s + _CHUNK, m)), buffer[: min(_CHUNK, m - s)]) for s in range(0, m, _CHUNK)]


def foreground_masks(
    sp: Splat, margin: float, side: NDArray[np.float64], chunks: list[tuple[slice, NDArray[np.float64]]]
) -> tuple[NDArray[np.bool_] | None, NDArray[np.bool_] | None]:
    """Step 4: ``(front0, front1)``, whether a contribution belongs to the foreground of its floor / ceil column.

    The foreground of a target pixel is every contribution within ``margin`` px of its
    largest disparity. None stands for "all of them" (``front1`` also when there is no
    ceil column). ``side`` ``(T,)`` is scratch.
    """
    m = sp.d.size
    pd, cid0, cid1, spl = sp.d, sp.cid0, sp.cid1, sp.spl
    dmax = side  # largest disparity per target pixel, minus the margin
    dmax[...] = -np.inf
    np.maximum.at(dmax, cid0, pd)
    if cid1 is not None:
        if sp.n_spl == m:
            np.maximum.at(dmax, cid1, pd)
        else:
            np.maximum.at(dmax, cid1[spl], pd[spl])
    dmax -= margin
    front0: NDArray[np.bool_] | None = np.empty(m, dtype=bool)
    for s, buf in chunks:
        np.greater_equal(pd[s], np.take(dmax, cid0[s], out=buf), out=front0[s])  # type: ignore[index]
    front1: NDArray[np.bool_] | None = None
    if cid1 is not None:
        front1 = np.empty(m, dtype=bool)
        for s, buf in chunks:
            np.greater_equal(pd[s], np.take(dmax, cid1[s], out=buf), out=front1[s])
        if sp.n_spl < m:
            front1 |= ~spl
        if front1.all():
            front1 = None
    if front0.all() and front1 is None:  # type: ignore[union-attr]
        front0 = None
    return front0, front1


def _occluded_references(
    beta: NDArray[np.float64], front0: NDArray[np.bool_], front1: NDArray[np.bool_] | None
) -> NDArray[np.intp]:
    """Step 5a: the contributions whose own target position (the column nearer to ``x - d``) is a nearer surface's."""
    lower = beta <= 0.5
    return np.flatnonzero(~np.where(lower, front0, front1) if front1 is not None else lower & ~front0)


def _occluded_layer(
    sp: Splat, front0: NDArray[np.bool_], front1: NDArray[np.bool_] | None, fill: float
) -> tuple[NDArray[np.intp], NDArray[np.float64], list[NDArray[np.float64]]]:
    """Step 4b: ``(ub, wsum_b, below)``, the occluded layer blended over the fill on the pixels it reaches.

    The few contributions outside the foreground are summed on the few target pixels they
    reach (compact ids ``ub``) and blended over the fill there: ``below`` (one array per
    channel), with total weight ``wsum_b``. Elsewhere ``below`` is the fill itself.
    """
    beta, pv, cid0, cid1 = sp.beta, sp.v, sp.cid0, sp.cid1
    b0 = np.flatnonzero(~front0)
    b1 = np.flatnonzero(~front1) if front1 is not None else b0[:0]
    ids = np.concatenate([cid0[b0], cid1[b1] if cid1 is not None and b1.size else b0[:0]])
    ub: NDArray[np.intp]
    ub, inv = np.unique(ids, return_inverse=True)
    wsum_b, below = _layer_sums(
        ub.size,
        inv[: b0.size],
        1.0 - beta[b0],
        pv[b0],
        inv[b0.size :] if b1.size else None,
        beta[b1] if b1.size else None,
        pv[b1],
    )
    _over(wsum_b, below, fill)
    return ub, wsum_b, below


def _target_rows(
    sp: Splat,
    fronts: tuple[NDArray[np.bool_] | None, NDArray[np.bool_] | None],
    occluded_layer: tuple[NDArray[np.intp], NDArray[np.float64], list[NDArray[np.float64]]] | None,
    fill: float,
    out: tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float64]],
    chunks: list[tuple[slice, NDArray[np.float64]]],
) -> None:
    """Step 4c: the target view's touched pixels ``rows`` ``(T, C)`` and their coverage ``cover`` ``(T,)``.

    The foreground layer (the only one without occlusion) takes every contribution, the
    occluded ones with weight 0 (``w * False = 0.0``, and adding 0.0 leaves a float sum
    unchanged, so this equals summing the foreground subset only); each pixel is
    ``F / max(w_F, 1) + (1 - min(w_F, 1)) · below``. ``out`` is ``(rows, cover, side)``, filled
    in place (``side`` ``(T,)`` is scratch). ``sp.beta`` is consumed (reused as a buffer).
    """
    rows, cover, side = out
    front0, front1 = fronts
    # w0 / w1: the floor / ceil column weights 1 - beta / beta so masked (w1 in place of beta)
    w0 = np.subtract(1.0, sp.beta)
    if front0 is not None:
        w0 *= front0
    w1 = sp.beta
    if front1 is not None:
        w1 *= front1
    sides = (sp.cid0, w0, sp.cid1, w1)
    nt = cover.size
    wsum = _foreground_sum(np.empty(nt), side, sides, None, chunks)
    np.minimum(wsum, 1.0, out=cover)  # coverage: foreground and occluded weight, capped at 1
    below = ub = None
    if occluded_layer is not None:
        ub, wsum_b, below = occluded_layer
        cover[ub] = np.minimum(wsum[ub] + wsum_b, 1.0)
    uncovered = 1.0 - np.minimum(wsum, 1.0) if fill != 0 else None
    uncovered_ub = 1.0 - np.minimum(wsum[ub], 1.0) if ub is not None else None
    norm = np.maximum(wsum, 1.0, out=wsum)
    o = np.empty(nt)
    for c in range(rows.shape[1]):
        _foreground_sum(o, side, sides, sp.v[:, c], chunks)
        o /= norm
        front_ub = o[ub] if ub is not None else None
        if uncovered is not None:  # fill != 0
            o += fill * uncovered
        if below is not None and front_ub is not None and uncovered_ub is not None:
            o[ub] = front_ub + below[c] * uncovered_ub
        rows[:, c] = o  # the target view, rounded to float32


def _layer_sums(
    nt: int,
    c0: NDArray[np.integer],
    a0: NDArray[np.float64],
    v0: NDArray[np.float32],
    c1: NDArray[np.integer] | None,
    a1: NDArray[np.float64] | None,
    v1: NDArray[np.float32],
) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
    """Total weight ``(T,)`` and the weighted value sum ``(T,)`` of every channel, for one layer.

    Contribution ``i`` of the floor columns adds ``a0[i] * v0[i]`` to target pixel ``c0[i]``;
    those of the ceil columns (``c1`` None: none) add ``a1[i] * v1[i]`` to ``c1[i]``. Each
    side is accumulated in contribution order (``np.add.at`` into zeros, the same sums as
    ``np.bincount``) and the two sides are then added. A few preallocated buffers serve all
    quantities, so no large temporary is allocated per quantity.
    """
    channels = v0.shape[1]
    sums = np.zeros((channels + 1, nt))  # weight, channel 0, channel 1, ...
    side = np.empty(nt) if c1 is not None else None
    p0 = np.empty(c0.size)
    p1 = np.empty(c1.size) if c1 is not None else None
    for q in range(channels + 1):
        if q == 0:
            x0, x1 = a0, a1
        else:
            x0 = np.multiply(a0, v0[:, q - 1], out=p0)
            x1 = None if c1 is None or a1 is None else np.multiply(a1, v1[:, q - 1], out=p1)
        np.add.at(sums[q], c0, x0)
        if c1 is not None and side is not None and x1 is not None:
            side[...] = 0.0
            np.add.at(side, c1, x1)
            sums[q] += side
    return sums[0], list(sums[1:])


def _foreground_sum(
    acc: NDArray[np.float64],
    side: NDArray[np.float64],
    sides: tuple[NDArray, NDArray[np.float64], NDArray | None, NDArray[np.float64] | None],
    values: NDArray[np.float32] | None,
    chunks: list[tuple[slice, NDArray[np.float64]]],
) -> NDArray[np.float64]:
    """Per target pixel, the sum of the weights (``values`` None) or of weight * value.

    ``sides`` is ``(c0, w0, c1, w1)``: contribution ``i`` adds ``w0[i] * values[i]`` to target
    pixel ``c0[i]`` (floor column) and ``w1[i] * values[i]`` to ``c1[i]`` (ceil column; ``c1``
    None: none). Each side is accumulated in contribution order (``np.add.at`` into zeros, the
    same sums as ``np.bincount``), the ceil side in ``side``, and the two are then added into
    ``acc``, which is returned. The products go chunk by chunk through the chunks' buffers.
    """
    c0, w0, c1, w1 = sides
    acc[...] = 0.0
    for s, buf in chunks:
        np.add.at(acc, c0[s], w0[s] if values is None else np.multiply(w0[s], values[s], out=buf))
    if c1 is not None and w1 is not None:
        side[...] = 0.0
        for s, buf in chunks:
            np.add.at(side, c1[s], w1[s] if values is None else np.multiply(w1[s], values[s], out=buf))
        acc += side
    return acc


def _output_planes(
    hp: int, wp: int, channels: int, fill: float, *, blank: bool = True
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_], NDArray[np.bool_]]:
    """``left``, ``right``, ``right_coverage``, ``left_mask`` and ``occluded``, blank or uninitialised.

    Blank: the views the fill, the coverage and the masks zero. ``blank=False`` leaves them
    uninitialised, for the compiled loops, which write every pixel (row by row, while the
    row is in cache: one pass over the planes instead of two). All five are views of one
    block: one allocation per frame instead of five. (It also lets glibc's malloc keep that
    memory for the next frame instead of returning it to the system and page-faulting it
    back, which otherwise costs more than the projection.)
    """
    shapes = [((hp, wp, channels), np.float32)] * 2 + [((hp, wp), np.float32), ((hp, wp), np.bool_), ((hp, wp), np.bool_)]
    view = hp * wp * channels * 4
    sizes = [view, view, hp * wp * 4, hp * wp, hp * wp]
    starts = [0]
    for size in sizes:  # 64-byte aligned planes
        starts.append(starts[-1] + -(-size // 64) * 64)
    block = (np.zeros if blank else np.empty)(starts[-1], dtype=np.uint8)
    planes: list[NDArray[Any]] = [block[a : a + s].view(dtype).reshape(shape)
                                  for a, s, (shape, dtype) in zip(starts, sizes, shapes)]
    if blank and fill != 0:
        planes[0][...] = fill
        planes[1][...] = fill
    return tuple(planes)  # type: ignore[return-value]


def _put_rows(dst: NDArray[np.float32], index: NDArray[np.integer], rows: NDArray[np.float32]) -> None:
    """``dst.reshape(-1, C)[index] = rows`` for float32 ``rows`` ``(N, C)``.

    The pixels are moved as opaque ``4 C``-byte items: one pass, much faster than numpy's
    row-by-row copy of ``C``-element sub-arrays.
    """
    channels = dst.shape[-1]
    item = np.dtype((np.void, 4 * channels))
    rows = np.ascontiguousarray(rows, dtype=np.float32)
    dst.reshape(-1, channels).view(item).reshape(-1)[index] = rows.view(item).reshape(-1)


def _blank_pair(shape: tuple[int, int], channels: int, divisor: int, fill: float) -> VirtualPair:
    """The pair of no hints: both views are the fill colour, nothing painted."""
    h, w = shape
    hp, wp = round_up(h, divisor), round_up(w, divisor)
    blank = np.full((hp, wp, channels), fill, dtype=np.float32)
    none = np.zeros((hp, wp), dtype=bool)
    return VirtualPair(blank, blank.copy(), none, np.zeros((hp, wp), np.float32), none.copy(),
                       pad_left=wp - w, pad_bottom=hp - h, shape=(h, w))


def _reproject_occluded(
    planes: tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_]],
    lidx: NDArray[np.integer],
    occ: NDArray[np.intp],
    occ_beta: NDArray[np.float64],
    occ_t0: NDArray[np.integer],
) -> None:
    """Step 5b: occluded reference pixels ``lidx[occ]`` show what the target shows at ``x - d``.

    ``planes`` is ``(left, right, occluded)``; the value is the linear interpolation of the
    target's columns ``occ_t0`` and ``occ_t0 + 1`` with weight ``occ_beta`` on the second.
    """
    left, right, occluded = planes
    channels = left.shape[-1]
    size = occluded.size
    rflat = right.reshape(-1, channels)
    ob = occ_beta.astype(np.float32)[:, None]
    lv = (1.0 - ob) * rflat[occ_t0] + ob * rflat[np.minimum(occ_t0 + 1, size - 1)]
    li = lidx[occ]
    left.reshape(-1, channels)[li] = lv
    occluded.reshape(-1)[li] = True


# --------------------------------------------------------------------------- the projector

#: Work (pixels of the pair plus 16 per painted pixel, the native render's balance of the two)
#: below which an extra render thread costs more than it saves (waking a helper thread and
#: waiting for it).
MIN_ROWS_WORK: int = 1 << 17


def render_threads(painted: int, pixels: int, threads: int | None = None) -> int:
    """Threads the native render uses for ``painted`` painted pixels on a pair of ``pixels``
    pixels: `worker_threads` of ``16 * painted + pixels`` units, one per `MIN_ROWS_WORK`."""
    return worker_threads(16 * int(painted) + int(pixels), MIN_ROWS_WORK, threads)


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
        backend: ``"native"`` (the compiled loops in ``vpp4dc.projection._kernels``), ``"numpy"`` (the
            vectorised implementation in this module) or ``"auto"`` (native when it was built,
            else numpy). Both give bit-identical pairs.
        threads: threads the compiled loops of a projection may use (the render's rows, the
            patterns' and the taps' loops; the pair does not depend on it). None:
            `vpp4dc.validation.thread_limit` (the CPUs this process may run on, capped by
            ``OMP_NUM_THREADS``); fewer for a small pair (see
            [`vpp4dc.projection.threads`][vpp4dc.projection.threads]). The numpy backend's own
            loops ignore it.
    """

    fill: float = attrs.field(default=0.0, converter=float)
    pad: bool = True
    occlusion: bool = True
    occlusion_margin: float = attrs.field(default=1.0, converter=float)
    splat: bool = True
    backend: str = "auto"
    threads: int | None = None

    def __attrs_post_init__(self) -> None:
        if self.threads is not None and (isinstance(self.threads, bool) or not isinstance(self.threads, int)
                                         or self.threads < 1):
            raise InputError(f"threads: must be an integer >= 1 or None (as many as useful), got {self.threads!r}")
        if self.backend not in _BACKENDS:
            raise InputError(f"backend: must be one of {list(_BACKENDS)}, got {self.backend!r}")
        if self.backend == "native" and _kernels is None:
            raise InputError("backend='native': vpp4dc.projection._kernels was not built here (no C compiler at install "
                             "time); use backend='numpy' or 'auto'")
        if not (0.0 <= self.fill <= 255.0):
            raise InputError(f"fill: must be a grey level in 0..255, got {self.fill!r}")
        if not np.isfinite(self.occlusion_margin) or self.occlusion_margin < 0:
            raise InputError(f"occlusion_margin: must be >= 0 px, got {self.occlusion_margin!r}")

    @property
    def native(self) -> bool:
        """Whether this projector runs the compiled loops (``backend`` native, or auto and built)."""
        return _kernels is not None and self.backend != "numpy"

    def project(
        self,
        hints: Hints,
        pattern: Pattern,
        image: NDArray[np.float32] | None,
        rng: np.random.Generator,
        *,
        divisor: int = 1,
    ) -> VirtualPair:
        """Paint ``pattern`` at ``hints`` (see [`Projector.project`][vpp4dc.projection.projector.Projector.project]), step by step.

        1. the winning taps ([`winning_taps`][vpp4dc.projection.projector.winning_taps]) and their values ([`painted_taps`][vpp4dc.projection.projector.painted_taps]);
        2. the padding ([`pair_padding`][vpp4dc.projection.projector.pair_padding]);
        3. to 5. splatting, occlusion, blending and the reference view ([`render`][vpp4dc.projection.projector.VirtualPatternProjector.render]).

        Raises:
            InputError: bad ``divisor``, an image of another size, a pattern returning arrays
                of the wrong shape, or a pair larger than `MAX_PAIR_PIXELS`.
        """
        with thread_cap(self.threads):  # (for the patterns' compiled loops too)
            return self._project(hints, pattern, image, rng, divisor)

    def _project(
        self, hints: Hints, pattern: Pattern, image: NDArray[np.float32] | None, rng: np.random.Generator, divisor: int
    ) -> VirtualPair:
        """`project`, inside its thread cap."""
        h, w = hints.shape
        if divisor < 1:
            raise InputError(f"divisor: must be >= 1, got {divisor}")
        if image is not None and tuple(image.shape[:2]) != (h, w):
            raise InputError(f"image has shape {image.shape[:2]} but the hints belong to {(h, w)}")
        ps = int(pattern.patch_size)
        n = len(hints)
        weights = np.asarray(pattern.weights(hints, image))
        if weights.shape != (ps * ps, n):
            raise InputError(f"pattern {pattern!r} returned weights of shape {weights.shape}, expected {(ps * ps, n)}")
        if n == 0:  # nothing to paint: both views are the fill colour
            return _blank_pair((h, w), int(pattern.channels), divisor, self.fill)
        whint, wk = winning_taps(hints, weights, ps, native=self.native)
        del weights
        taps = painted_taps(hints, pattern, image, rng, whint, wk)
        del whint, wk
        pad_left, hp, wp = pair_padding(taps, (h, w), divisor, pad=self.pad, splat=self.splat)
        if self.native:  # (the compiled render finds its rows itself)
            return self._render_native(taps, pad_left, (hp, wp), (h, w))
        rows = (int(hints.y.min()) - ps // 2, min(int(hints.y.max()) + ps // 2, h - 1))
        return self.render(taps, n, pad_left, (hp, wp), (h, w), rows)

    def render(
        self,
        taps: PaintedTaps,
        n_hints: int,
        pad_left: int,
        padded: tuple[int, int],
        shape: tuple[int, int],
        rows: tuple[int, int],
    ) -> VirtualPair:
        """Steps 3 to 5: splatting, occlusion, blending and the reference view, as a [`VirtualPair`][vpp4dc.projection.projector.VirtualPair].

        The compiled loops (one call) or numpy ([`splat_contributions`][vpp4dc.projection.projector.splat_contributions],
        [`foreground_masks`][vpp4dc.projection.projector.foreground_masks] and the blending helpers), as [`native`][vpp4dc.projection.projector.VirtualPatternProjector.native] says.

        Args:
            taps: the painted reference pixels (step 1).
            n_hints: the number of hints they come from (kept for callers; the rendering does
                not need it).
            pad_left: the left padding (step 2).
            padded: ``(Hp, Wp)`` of the pair (step 2).
            shape: ``(H, W)`` of the unpadded image.
            rows: ``(first, last)`` image row the patches reach.
        """
        if self.native:
            return self._render_native(taps, pad_left, padded, shape)
        return self._render_numpy(taps, pad_left, padded, shape, rows)

    def _render_numpy(
        self, taps: PaintedTaps, pad_left: int, padded: tuple[int, int], shape: tuple[int, int], rows: tuple[int, int]
    ) -> VirtualPair:
        """Steps 3-5 in numpy; ``rows`` is the ``(first, last)`` image row the patches reach."""
        hp, wp = padded
        channels = int(taps.values.shape[1])
        sp = splat_contributions(taps, pad_left, wp, hp * wp, rows, pad=self.pad, splat=self.splat)
        nt = sp.touched.size
        target = np.empty((nt, channels), dtype=np.float32), np.empty(nt, dtype=np.float32), np.empty(nt)
        chunks = _chunks(sp.d.size)
        front0 = front1 = None
        if self.occlusion and sp.d.size:
            front0, front1 = foreground_masks(sp, self.occlusion_margin, target[2], chunks)
        occ = layer = None
        if front0 is not None:  # step 5a before step 4c consumes beta
            occ = _occluded_references(sp.beta, front0, front1)
            occ_beta, occ_t0 = sp.beta[occ], sp.t0[occ]
            layer = _occluded_layer(sp, front0, front1, self.fill)
        _target_rows(sp, (front0, front1), layer, self.fill, target, chunks)
        del chunks, layer
        left, right, coverage, left_mask, occluded = _output_planes(hp, wp, channels, self.fill)
        _put_rows(right, sp.touched, target[0])
        coverage.reshape(-1)[sp.touched] = target[1]
        del target
        # 5. the reference view: painted pixels show their pattern; occluded ones re-project
        _put_rows(left, sp.lidx, sp.v)
        left_mask.reshape(-1)[sp.lidx] = True
        if occ is not None and occ.size:
            _reproject_occluded((left, right, occluded), sp.lidx, occ, occ_beta, occ_t0)
        return VirtualPair(left=left, right=right, left_mask=left_mask, right_coverage=coverage, occluded=occluded,
                           pad_left=int(pad_left), pad_bottom=int(hp - shape[0]), shape=shape)

    def _render_native(
        self, taps: PaintedTaps, pad_left: int, padded: tuple[int, int], shape: tuple[int, int]
    ) -> VirtualPair:
        """Steps 3-6 in the compiled loops: the same rules and sums as numpy, row by row (see ``_kernels.c``)."""
        hp, wp = padded
        channels = int(taps.values.shape[1])
        left, right, coverage, left_mask, occluded = _output_planes(hp, wp, channels, self.fill, blank=False)
        _kernels.render(  # writes every pixel of the five planes
            np.ascontiguousarray(taps.y, dtype=np.int32), np.ascontiguousarray(taps.x, dtype=np.int32),
            np.ascontiguousarray(taps.disparity, dtype=np.float64), np.ascontiguousarray(taps.values, dtype=np.float32),
            channels, int(pad_left), int(wp), int(hp), int(self.splat), int(self.pad), int(self.occlusion),
            float(self.occlusion_margin), float(self.fill),
            left, right, coverage, left_mask.view(np.uint8), occluded.view(np.uint8),
            render_threads(len(taps.y), hp * wp, self.threads),
        )
        return VirtualPair(left=left, right=right, left_mask=left_mask, right_coverage=coverage, occluded=occluded,
                           pad_left=int(pad_left), pad_bottom=int(hp - shape[0]), shape=shape)
