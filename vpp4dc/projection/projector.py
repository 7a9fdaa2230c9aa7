"""The virtual-pattern projector: paints a pattern coherently into a fictitious stereo pair.

Everything here works in the canonical orientation (target camera to the right, a hint at
column ``x`` with disparity ``d`` appears at ``x - d``); :class:`vpp4dc.geometry.rig.VirtualRig`
turns other rigs into this one.

What :class:`VirtualPatternProjector` does, step by step:

1. **Reference view.** The pattern's taps are painted around every hint. Where patches of
   different hints overlap, the tap with the highest weight wins (weights compared after
   rounding to multiples of 2⁻²⁰, so weights below 2⁻²¹ count as unpainted; ties: nearer
   hint, then the hint later in the hint list, which is raster order for hints made from a
   map). Each painted pixel takes the disparity of its hint.
2. **Left padding.** A painted pixel at column ``x`` lands at ``x - d`` in the target; when
   that is left of the image, both views are padded on the left by
   ``P = ceil(max(d - x))`` columns (then rounded up so the padded width is a multiple of
   the matcher's divisor; the height is padded at the bottom likewise). The matcher's
   output is cropped back with :meth:`VirtualPair.crop`. With ``pad=False``, painted pixels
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

Implementation: the cost follows the number of hints, not the image area. Every stage works
on the list of painted taps (one per painted reference pixel) and on compact ids of the
target pixels they reach; the scratch grids cover only the hints' bounding box or band of
rows. What remains per pixel is zero-filling the output planes (one block) and, for the
adaptive pattern, the grey levels of the rows the patches reach. Two backends implement it: ``"numpy"`` (vectorised, in this module)
and ``"native"`` (compiled loops in ``vpp4dc/projection/_kernels.c``, built at install time when a C
compiler is present; ``"auto"``, the default, uses it when built). They agree exactly on the
padding, the masks and the winners; the native backend adds a target pixel's contributions
hint by hint (for cache locality) where numpy adds floor columns, then ceil columns, offset
by offset, so a float64 sum of three or more contributions may differ in its last bit and a
float32 value by one ulp. Both agree with :class:`~vpp4dc.projection.reference_projector.ReferenceProjector`
within 1e-4. ``benchmarks/bench_projector.py`` and ``bench_projector_targets.py`` measure the cost.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError
from vpp4dc.geometry.hints import Hints
from vpp4dc.projection.pattern import Pattern, patch_offsets

try:  # the compiled loops (vpp4dc/projection/_kernels.c), built at install time when a C compiler is there
    from vpp4dc.projection import _kernels
except ImportError:  # pragma: no cover - pure-python installs
    _kernels = None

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
    return -(-int(value) // int(divisor)) * int(divisor)  # exact for Python ints of any size


def _check_pair_size(h: int, w: int, divisor: int, disparity: NDArray[np.float64]) -> None:
    """Raise InputError when an ``(h, w)`` pair padded to ``divisor`` exceeds :data:`MAX_PAIR_PIXELS`."""
    hp, wp = _round_up(h, divisor), _round_up(w, divisor)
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
    uncovered = None if below is None else 1.0 - np.minimum(wsum, 1.0)
    for c, a in enumerate(acc):
        a /= norm
        if below is not None:
            a += (below if np.isscalar(below) else below[c]) * uncovered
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
    """
    h, w = hints.shape
    n = len(hints)
    empty = np.zeros(0, dtype=np.int64)
    shared = weights.strides[1] == 0  # the same weights for every hint (plain square patches)
    if shared:
        # (with no hints this raises IndexError, as it always has: a known issue, pinned by
        # tests/test_projector_properties.py::test_no_hints_gives_an_empty_pair)
        qk = np.rint(weights[:, 0].astype(np.float64) * (1 << _WEIGHT_BITS)).astype(np.int64)
    if n == 0:
        return empty, empty
    p2 = patch_size * patch_size
    r = patch_size // 2
    dy, dx = patch_offsets(patch_size)
    hy, hx = hints.y.astype(np.int64), hints.x.astype(np.int64)
    # grid over the hints' bounding box padded by r: tap k of a hint is corner + shift[k]
    y0, x0 = int(hy.min()), int(hx.min())
    gh, wr = int(hy.max()) - y0 + 1 + 2 * r, int(hx.max()) - x0 + 1 + 2 * r
    shift = (dy.astype(np.int64) + r) * wr + (dx + r)
    corner = (hy - y0) * wr + (hx - x0)
    rank = _stable_rank(hints.disparity)
    scale = float(1 << _WEIGHT_BITS)
    # only hints closer than r to the border have taps outside the image
    border = np.flatnonzero((hy < r) | (hy >= h - r) | (hx < r) | (hx >= w - r))
    if border.size:
        by, bx = hy[border][None, :] + dy[:, None], hx[border][None, :] + dx[:, None]
        inside = (by >= 0) & (by < h) & (bx >= 0) & (bx < w)  # (p2, n_border)

    if shared:
        # Shared weights: one quantised weight per offset and every hint a candidate, as a
        # (K, n) array of the K offsets that paint at all. Only the order of the keys
        # matters, so the weight is replaced by its rank among the K weights: the keys then
        # fit int32 (half the memory traffic of int64).
        ks = np.flatnonzero(qk > 0)
        if not ks.size:
            return empty, empty
        level = np.searchsorted(np.unique(qk[ks]), qk[ks]) + 1
        bits = max(int(n - 1).bit_length(), 1)
        ktype = np.int32 if int(level.max()) < (1 << (31 - bits)) else np.int64
        key = (level.astype(ktype) << bits)[:, None] | rank.astype(ktype)[None, :]
        if border.size:  # taps outside the image get key -1: they never win
            kb = key[:, border]
            kb[~inside[ks]] = -1
            key[:, border] = kb
        # One offset at a time: its taps sit on distinct pixels (so do the hints), so a
        # gather-max-scatter is an exact scatter-max, and tap k of every hint is the grid
        # shifted by shift[k] at the corners: no per-tap index arrays.
        best = np.zeros(gh * wr, dtype=ktype)  # every real key is > 0
        for j, k in enumerate(ks):
            grid = best[shift[k] :]
            cur = grid[corner]
            np.maximum(cur, key[j], out=cur)
            grid[corner] = cur
        whint = [np.flatnonzero(best[shift[k] :][corner] == key[j]) for j, k in enumerate(ks)]
        return np.concatenate(whint), np.repeat(ks, [a.size for a in whint])

    # Per-tap weights: a tap is a candidate when its quantised weight rint(w * 2**20) is > 0,
    # i.e. w > 2**-21 (scaling by a power of two is exact, so rint(w * 2**20) is exact in the
    # weights' own precision too: float32 weights need no float64 copy). Candidates are
    # listed as flat ids k * n + hint, offset-major like np.nonzero.
    q = weights if weights.dtype in (np.float32, np.float64) else weights.astype(np.float64)
    valid = q > 2.0 ** -(_WEIGHT_BITS + 1)
    if border.size:
        valid[:, border] &= inside
    vid = np.flatnonzero(valid)
    kv = np.repeat(np.arange(p2, dtype=np.int64), np.count_nonzero(valid, axis=1))
    del valid
    hv = vid - kv * n
    qw = np.take(q, vid)
    del vid
    qw *= scale
    np.rint(qw, out=qw)
    key = qw.astype(np.int64)
    del qw
    key <<= _RANK_BITS
    key |= np.take(rank, hv)
    index = np.take(corner, hv)
    index += np.take(shift, kv)
    best = np.zeros(gh * wr, dtype=np.int64)  # every real key is > 0
    np.maximum.at(best, index, key)
    win = np.flatnonzero(np.take(best, index) == key)
    return np.take(hv, win), np.take(kv, win)


def _native_winners(hints: Hints, weights: NDArray, patch_size: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """:func:`_reference_winners` in the compiled loops (the same keys, the same order)."""
    h, w = hints.shape
    n = len(hints)
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    p2 = patch_size * patch_size
    shared = weights.strides[1] == 0
    wts = weights[:, 0] if shared else weights
    if wts.dtype not in (np.float32, np.float64):
        wts = wts.astype(np.float64)
    wts = np.ascontiguousarray(wts)
    out_hint = np.empty(p2 * n, dtype=np.int64)
    out_k = np.empty(p2 * n, dtype=np.int64)
    count = _kernels.winners(
        np.ascontiguousarray(hints.y, dtype=np.int32), np.ascontiguousarray(hints.x, dtype=np.int32),
        _stable_rank(hints.disparity), wts, wts.dtype.itemsize, int(shared), int(patch_size), int(h), int(w),
        out_hint, out_k,
    )
    return out_hint[:count], out_k[:count]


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
            x1 = None if c1 is None else np.multiply(a1, v1[:, q - 1], out=p1)
        np.add.at(sums[q], c0, x0)
        if c1 is not None:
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
    if c1 is not None:
        side[...] = 0.0
        for s, buf in chunks:
            np.add.at(side, c1[s], w1[s] if values is None else np.multiply(w1[s], values[s], out=buf))
        acc += side
    return acc


def _output_planes(
    hp: int, wp: int, channels: int, fill: float
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_], NDArray[np.bool_]]:
    """Blank ``left``, ``right`` (the fill), ``right_coverage``, ``left_mask`` and ``occluded``.

    All five are views of one zeroed block: one allocation per frame instead of five. (It
    also lets glibc's malloc keep that memory for the next frame instead of returning it to
    the system and page-faulting it back, which otherwise costs more than the projection.)
    """
    shapes = [((hp, wp, channels), np.float32)] * 2 + [((hp, wp), np.float32), ((hp, wp), np.bool_), ((hp, wp), np.bool_)]
    sizes = [math.prod(shape) * np.dtype(dtype).itemsize for shape, dtype in shapes]
    starts = np.cumsum([0] + [-(-s // 64) * 64 for s in sizes])  # 64-byte aligned planes
    block = np.zeros(int(starts[-1]), dtype=np.uint8)
    planes = [block[a : a + s].view(dtype).reshape(shape) for a, s, (shape, dtype) in zip(starts, sizes, shapes)]
    if fill != 0:
        planes[0][...] = fill
        planes[1][...] = fill
    return tuple(planes)


def _put_rows(dst: NDArray[np.float32], index: NDArray[np.int64], rows: NDArray[np.float32]) -> None:
    """``dst.reshape(-1, C)[index] = rows`` for float32 ``rows`` ``(N, C)``.

    The pixels are moved as opaque ``4 C``-byte items: one pass, much faster than numpy's
    row-by-row copy of ``C``-element sub-arrays.
    """
    channels = dst.shape[-1]
    item = np.dtype((np.void, 4 * channels))
    rows = np.ascontiguousarray(rows, dtype=np.float32)
    dst.reshape(-1, channels).view(item).reshape(-1)[index] = rows.view(item).reshape(-1)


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
    """

    fill: float = attrs.field(default=0.0, converter=float)
    pad: bool = True
    occlusion: bool = True
    occlusion_margin: float = attrs.field(default=1.0, converter=float)
    splat: bool = True
    backend: str = "auto"

    def __attrs_post_init__(self) -> None:
        if self.backend not in _BACKENDS:
            raise InputError(f"backend: must be one of {list(_BACKENDS)}, got {self.backend!r}")
        if self.backend == "native" and _kernels is None:
            raise InputError("backend='native': vpp4dc.projection._kernels was not built here (no C compiler at install "
                             "time); use backend='numpy' or 'auto'")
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
        fill = self.fill
        if n == 0:  # nothing to paint: both views are the fill colour
            hp, wp = _round_up(h, divisor), _round_up(w, divisor)
            blank = np.full((hp, wp, channels), fill, dtype=np.float32)
            none = np.zeros((hp, wp), dtype=bool)
            return VirtualPair(blank, blank.copy(), none, np.zeros((hp, wp), np.float32), none.copy(),
                               pad_left=wp - w, pad_bottom=hp - h, shape=(h, w))

        native = _kernels is not None and self.backend != "numpy"
        # 1. reference view: the painted taps (one per painted pixel), in the order (k, hint)
        whint, wk = _native_winners(hints, weights, ps) if native and ps <= 9 else _reference_winners(hints, weights, ps)
        del weights
        dy, dx = patch_offsets(ps)
        py = np.take(hints.y, whint)  # int32, like the hints
        py += np.take(dy, wk)
        px = np.take(hints.x, whint)
        px += np.take(dx, wk)
        pd = np.take(hints.disparity, whint)
        pv = np.asarray(pattern.values(hints, image, rng, whint, wk), dtype=np.float32)
        if pv.shape != (whint.size, channels):
            raise InputError(f"pattern {pattern!r} returned values of shape {pv.shape}, expected {(whint.size, channels)}")
        del wk

        # 2. padding
        pad_left = 0
        if self.pad and pd.size:
            need = (pd - px) if self.splat else np.rint(pd - px)
            pad_left = max(0, int(math.ceil(float(np.max(need)))))
            del need
            _check_pair_size(h, w + pad_left + 1, divisor, pd)  # before px + pad_left can overflow int32
            if self.splat and float(np.min((px + pad_left) - pd)) < 0:  # rounding of d - x
                pad_left += 1
        wp = _round_up(w + pad_left, divisor)
        pad_left = wp - w
        hp = _round_up(h, divisor)
        size = hp * wp
        _check_pair_size(hp, wp, 1, pd)
        itype = np.int32 if size < 2**31 - 1 else np.int64  # flat pixel ids (int32: half the memory)

        if native:
            return self._native_rest(py, px, pd, pv, whint, n, channels, pad_left, wp, hp, h, w)
        del whint

        # 3. target view: splat every painted reference pixel at t = x + P - d
        t = (px + pad_left) - pd
        if not self.pad:  # pixels whose target position is left of the image are not drawn
            keep = t >= 0
            py, px, pd, pv, t = py[keep], px[keep], pd[keep], pv[keep], t[keep]
        m = pd.size
        lidx = py.astype(itype) * wp  # reference pixel ids
        lidx += px
        lidx += pad_left
        c0 = np.floor(t) if self.splat else np.rint(t)
        beta = np.subtract(t, c0, out=t) if self.splat else np.zeros(m)  # (t - floor(t), in place)
        del t
        t0 = py.astype(itype) * wp  # floor column ids
        t0 += c0.astype(itype)
        del c0, py, px
        spl = beta > 0  # contributions that also reach the next column
        n_spl = int(np.count_nonzero(spl))
        # ceil column where beta > 0; elsewhere the floor column again (weight 0 there)
        t1 = t0 + spl if n_spl else None
        # Compact ids of the touched target pixels, so that the sums below cost per
        # contribution rather than per image pixel. The marks cover the band of rows the
        # patches reach (ids relative to ``lo``), from one row above: a position ``x - d``
        # just below 0 (within the padding tolerance) puts the floor column at -1, i.e. the
        # last pixel of the row above. In row 0 that is id -1: then the marks cover the whole
        # image plus a spare last slot (id ``size``) for it, as they always did.
        if m and int(t0.min()) >= 0:
            lo = max(int(hints.y.min()) - ps // 2 - 1, 0) * wp
            hi = (min(int(hints.y.max()) + ps // 2, h - 1) + 1) * wp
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
        nt = touched.size
        # the target view's touched pixels and their coverage, filled in step 4 (allocated
        # now, before the temporaries of step 4, so that those free one contiguous region
        # which the output planes can reuse instead of growing the heap)
        rows = np.empty((nt, channels), dtype=np.float32)
        cover = np.empty(nt, dtype=np.float32)
        lookup = np.empty(hi - lo + 1, dtype=itype)  # only touched entries are ever read
        lookup[touched] = np.arange(nt, dtype=itype)
        if lo:
            touched += lo
        cid0 = lookup[band(t0)]
        cid1 = None if t1 is None else lookup[band(t1)]
        del lookup, t1

        # Work buffers for step 4: one value per target pixel, and one per contribution of a
        # chunk. Per-contribution temporaries go chunk by chunk, in contribution order (so
        # every sum adds the same terms in the same order), and stay small and in cache.
        side = np.empty(nt)
        buffer = np.empty(min(m, _CHUNK))
        chunks = [(slice(s, min(s + _CHUNK, m)), buffer[: min(_CHUNK, m - s)]) for s in range(0, m, _CHUNK)]

        # 4. occlusion: the foreground of a target pixel is every contribution within the
        #    margin of its largest disparity; front0 / front1 say whether a contribution
        #    belongs to the foreground of its floor / ceil column (None: all of them do)
        front0 = front1 = None
        if self.occlusion and m:
            dmax = side  # largest disparity per target pixel, minus the margin
            dmax[...] = -np.inf
            np.maximum.at(dmax, cid0, pd)
            if cid1 is not None:
                if n_spl == m:
                    np.maximum.at(dmax, cid1, pd)
                else:
                    np.maximum.at(dmax, cid1[spl], pd[spl])
            dmax -= self.occlusion_margin
            front0 = np.empty(m, dtype=bool)
            for s, buf in chunks:
                np.greater_equal(pd[s], np.take(dmax, cid0[s], out=buf), out=front0[s])
            if cid1 is not None:
                front1 = np.empty(m, dtype=bool)
                for s, buf in chunks:
                    np.greater_equal(pd[s], np.take(dmax, cid1[s], out=buf), out=front1[s])
                if n_spl < m:
                    front1 |= ~spl
                if front1.all():
                    front1 = None
            if front0.all() and front1 is None:
                front0 = None
            del dmax
        del pd, spl
        # the painted reference pixels whose own target position (the column nearer to
        # x - d) belongs to a nearer surface: step 5 re-projects the foreground there
        occ = None
        if front0 is not None:
            lower = beta <= 0.5
            occ = np.flatnonzero(~np.where(lower, front0, front1) if front1 is not None else lower & ~front0)
            del lower
            occ_beta, occ_t0 = beta[occ], t0[occ]
        del t0

        # Occluded layer: the few contributions outside the foreground, summed on the few
        # target pixels they reach (ids ``ub``) and blended over the fill there: ``below``.
        # Elsewhere ``below`` is the fill itself (no occluded weight), so the final
        # out = F / max(w_F, 1) + (1 - min(w_F, 1)) * below needs it only on ``ub``.
        below = wsum_b = None
        if front0 is not None:
            b0 = np.flatnonzero(~front0)
            b1 = np.flatnonzero(~front1) if front1 is not None else b0[:0]
            ub, inv = np.unique(np.concatenate([cid0[b0], cid1[b1] if b1.size else b0[:0]]), return_inverse=True)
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
            del b0, b1, inv

        # Foreground layer (the only one without occlusion): every contribution, the occluded
        # ones with weight 0 (w * False = 0.0, and adding 0.0 leaves a float sum unchanged, so
        # this equals summing the foreground subset only). w0 / w1: the floor / ceil column
        # weights 1 - beta / beta so masked (w1 in place of beta, not needed any more).
        w0 = np.subtract(1.0, beta)
        if front0 is not None:
            w0 *= front0
        w1 = beta
        if front1 is not None:
            w1 *= front1
        del beta

        sides = (cid0, w0, cid1, w1)
        wsum = _foreground_sum(np.empty(nt), side, sides, None, chunks)
        # coverage: foreground and occluded weight, capped at 1
        np.minimum(wsum, 1.0, out=cover)
        if below is not None:
            cover[ub] = np.minimum(wsum[ub] + wsum_b, 1.0)
        # out = F / max(w_F, 1) + (1 - min(w_F, 1)) * below
        uncovered = None if fill == 0 else 1.0 - np.minimum(wsum, 1.0)
        uncovered_ub = None if below is None else 1.0 - np.minimum(wsum[ub], 1.0)
        norm = np.maximum(wsum, 1.0, out=wsum)
        del wsum, wsum_b
        o = np.empty(nt)
        for c in range(channels):
            _foreground_sum(o, side, sides, pv[:, c], chunks)
            o /= norm
            front_ub = None if below is None else o[ub]
            if fill != 0:
                o += fill * uncovered
            if below is not None:
                o[ub] = front_ub + below[c] * uncovered_ub
            rows[:, c] = o  # the target view, rounded to float32
        del buffer, chunks, side, o, norm, uncovered, sides, cid0, cid1, w0, w1, front0, front1

        left, right, coverage, left_mask, occluded = _output_planes(hp, wp, channels, fill)
        _put_rows(right, touched, rows)
        coverage.reshape(-1)[touched] = cover
        del rows, cover, touched

        # 5. the reference view: painted pixels show their pattern; occluded ones re-project
        #    what the target shows at x - d (linear interpolation of the two columns)
        _put_rows(left, lidx, pv)
        left_mask.reshape(-1)[lidx] = True
        if occ is not None and occ.size:
            rflat = right.reshape(-1, channels)
            ob = occ_beta.astype(np.float32)[:, None]
            lv = (1.0 - ob) * rflat[occ_t0] + ob * rflat[np.minimum(occ_t0 + 1, size - 1)]
            li = lidx[occ]
            left.reshape(-1, channels)[li] = lv
            occluded.reshape(-1)[li] = True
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

    def _native_rest(self, py: NDArray, px: NDArray, pd: NDArray, pv: NDArray, whint: NDArray, n: int, channels: int,
                     pad_left: int, wp: int, hp: int, h: int, w: int) -> VirtualPair:
        """Steps 3-5 in the compiled loops (the same rules; sums in the order (hint, k), see _kernels.c)."""
        left, right, coverage, left_mask, occluded = _output_planes(hp, wp, channels, self.fill)
        _kernels.splat(
            np.ascontiguousarray(py, dtype=np.int32), np.ascontiguousarray(px, dtype=np.int32),
            np.ascontiguousarray(pd, dtype=np.float64), np.ascontiguousarray(pv, dtype=np.float32),
            np.ascontiguousarray(whint, dtype=np.int64), int(n),
            channels, int(pad_left), int(wp), int(hp), int(self.splat), int(self.pad), int(self.occlusion),
            float(self.occlusion_margin), float(self.fill),
            left, right, coverage, left_mask.view(np.uint8), occluded.view(np.uint8),
        )
        return VirtualPair(left=left, right=right, left_mask=left_mask, right_coverage=coverage, occluded=occluded,
                           pad_left=int(pad_left), pad_bottom=int(hp - h), shape=(h, w))
