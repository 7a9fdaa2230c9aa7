"""Virtual patterns: what is painted around each hint, identically in both views.

A [`Pattern`][vpp4dc.projection.pattern.Pattern] gives, for every hint and every pixel offset of its square patch (a
*tap*, indexed ``(hint, k)`` with ``k`` the offset's position in the patch's raster order,
see [`patch_offsets`][vpp4dc.projection.pattern.patch_offsets]), a weight and a value to paint. Where patches of different hints
overlap in the reference view, the tap with the highest weight wins (ties: the nearer hint,
then the later hint in the hint list). For plain square patches the weight is the spatial
term ``exp(-(dx² + dy²) / 2)`` so the closest hint centre wins; the adaptive pattern uses
the paper's bilateral weight and leaves out taps whose weight is not above its threshold.

Values are float32 in 0..255 with 1 (grey) or 3 (RGB) channels. Every random value comes
from the ``numpy.random.Generator`` passed in, so a seed fixes the pattern.
"""

from __future__ import annotations

import functools
import sys
from typing import Protocol, runtime_checkable

import attrs
import cv2
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError
from vpp4dc.geometry.hints import Hints
from vpp4dc.projection.threads import worker_threads

try:  # the compiled loops (vpp4dc/projection/_kernels.c), built at install time when a C compiler is there
    from vpp4dc.projection import _kernels
except ImportError:  # pragma: no cover - pure-python installs
    _kernels = None  # type: ignore[assignment]

PATCH_SIZES: tuple[int, ...] = (1, 3, 5, 7, 9)


def _patch_size(instance: object, attribute: attrs.Attribute, value: int) -> None:
    if value not in PATCH_SIZES:
        raise InputError(f"patch_size: must be one of {PATCH_SIZES}, got {value!r}")


@runtime_checkable
class Pattern(Protocol):
    """Something that paints hints (see the module documentation)."""

    @property
    def patch_size(self) -> int:
        """Side of the square patch in pixels (odd)."""
        ...

    @property
    def channels(self) -> int:
        """1 (grey) or 3 (RGB): the channels of the virtual images."""
        ...

    @property
    def needs_image(self) -> bool:
        """True when the pattern reads the real image (RGB, adaptive)."""
        ...

    def weights(self, hints: Hints, image: NDArray[np.float32] | None) -> NDArray[np.float32]:
        """``(patch_size², N)`` float32 weights in [0, 1] (offset-major); 0 = not painted.

        Args:
            hints: hints in the canonical orientation.
            image: ``(H, W, 3)`` float32 0..255 real image in the same orientation, or None.
        """
        ...

    def values(
        self,
        hints: Hints,
        image: NDArray[np.float32] | None,
        rng: np.random.Generator,
        hint: NDArray[np.int64],
        k: NDArray[np.int64],
    ) -> NDArray[np.float32]:
        """``(M, C)`` float32 values 0..255 of the taps ``(hint[i], k[i])``.

        Random patterns draw the values of *every* tap from ``rng`` before selecting, so a
        tap's value does not depend on which other taps were asked for.
        """
        ...


@functools.lru_cache(maxsize=16)
def _patch_offsets(patch_size: int) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
    """`patch_offsets`, computed once per size (read-only; ``np.mgrid`` costs ~40 µs a call)."""
    r = patch_size // 2
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    out = dy.reshape(-1).astype(np.int32), dx.reshape(-1).astype(np.int32)
    for a in out:
        a.flags.writeable = False
    return out


def patch_offsets(patch_size: int) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
    """``(dy, dx)``, each ``(patch_size²,)`` int32, of a square patch in raster order."""
    dy, dx = _patch_offsets(int(patch_size))
    return dy.copy(), dx.copy()


def spatial_weights(patch_size: int, sigma: float = 1.0) -> NDArray[np.float32]:
    """``(patch_size²,)`` float32 ``exp(-(dx² + dy²) / (2 sigma²))`` in raster order."""
    dy, dx = patch_offsets(patch_size)
    r2 = dy.astype(np.float64) ** 2 + dx.astype(np.float64) ** 2
    return np.exp(-r2 / (2.0 * sigma**2)).astype(np.float32)


#: ITU-R BT.601 weights of R, G and B (OpenCV's), float32
BT601: tuple[np.float32, np.float32, np.float32] = (np.float32(0.299), np.float32(0.587), np.float32(0.114))


def luminance(image: NDArray[np.float32]) -> NDArray[np.float32]:
    """``(H, W)`` float32 grey 0..255 from ``(H, W, 3)`` RGB (ITU-R BT.601 weights, as OpenCV).

    Per pixel ``(r * 0.299 + g * 0.587) + b * 0.114`` in float32, each operation rounded
    (no fused multiply-add), so a pixel's grey level does not depend on where it sits in the
    array: a band of rows or a gathered row of tap pixels gives the very values of the full
    image. (OpenCV's conversion differs by one ulp between its vector loop and its scalar
    tail, so it does depend on the position.) One compiled pass when the module is built, the
    same values in numpy otherwise. A 1-channel image is returned as it is.
    """
    if image.shape[2] == 1:
        return image[:, :, 0]
    rgb = np.ascontiguousarray(image, dtype=np.float32)
    out = np.empty(rgb.shape[:2], dtype=np.float32)
    if _kernels is not None and rgb.shape[2] == 3:
        _kernels.luminance(rgb, out, 0, worker_threads(out.size))
        return out
    cr, cg, cb = BT601
    np.multiply(rgb[:, :, 0], cr, out=out)
    out += rgb[:, :, 1] * cg
    out += rgb[:, :, 2] * cb
    return out


def rounded_grey(image: NDArray[np.float32]) -> NDArray[np.uint8]:
    """``rint(clip(luminance(image), 0, 255))`` (half to even; NaN gives 0) as ``(H, W)`` uint8."""
    if image.shape[2] == 3 and _kernels is not None:
        rgb = np.ascontiguousarray(image, dtype=np.float32)
        out = np.empty(rgb.shape[:2], dtype=np.uint8)
        _kernels.luminance(rgb, out, 1, worker_threads(out.size))
        return out
    lum = np.nan_to_num(luminance(image), nan=0.0, posinf=255.0, neginf=0.0)
    return np.clip(np.rint(lum), 0, 255).astype(np.uint8)


def _need_image(image: NDArray[np.float32] | None, who: str) -> NDArray[np.float32]:
    if image is None:
        raise InputError(f"the {who} pattern needs the RGB image, but no image was given")
    return image


#: numpy's bit generators of 64-bit words whose 32-bit draws split each word, low half first
_RAW64 = (np.random.PCG64, np.random.PCG64DXSM, np.random.SFC64, np.random.Philox)
#: fewer 32-bit draws than this: numpy's own draws (reading the generator's state costs more than it saves)
_RAW_WORDS = 4096


def _uint8_draws(rng: np.random.Generator, count: int) -> NDArray[np.uint8]:
    """``rng.integers(0, 256, size=count, dtype=np.uint8)``, drawn faster: the same bytes, the same state after.

    numpy fills full-range uint8 draws from the bytes of successive 32-bit draws, low byte
    first, one 32-bit draw per 4 bytes; so ``ceil(count / 4)`` full-range uint32 draws, read as
    little-endian bytes, are the same values and leave the generator in the same state, in one
    pass instead of one call per byte (the generator's state is never set by hand). On a
    big-endian machine: the uint8 draws themselves. ``tests/test_projector_native_steps.py``
    checks the bytes and the state against numpy's for every bit generator numpy ships, so a
    numpy that fills them otherwise fails the tests instead of changing patterns unnoticed.
    """
    if sys.byteorder != "little":  # pragma: no cover - no big-endian CI
        return rng.integers(0, 256, size=count, dtype=np.uint8)
    words = (count + 3) // 4
    bits = rng.bit_generator
    if words >= _RAW_WORDS and type(bits) in _RAW64 and not bits.state["has_uint32"]:
        # A generator of 64-bit words that keeps no 32-bit half: its 32-bit draws are the low
        # then the high half of each word, so the raw words read as uint32 are the same draws
        # (in half the time); an odd last draw is numpy's own (it keeps the other half, as
        # numpy's draws would). The state after differs only in the value of the kept half
        # where none is kept (not used by any later draw).
        draws = bits.random_raw(words // 2).view(np.uint32)
        if words % 2:
            draws = np.concatenate([draws, rng.integers(0, 1 << 32, size=1, dtype=np.uint32)])
        return draws.view(np.uint8)[:count]
    return rng.integers(0, 1 << 32, size=words, dtype=np.uint32).view(np.uint8)[:count]


@attrs.frozen
class RandomPattern:
    """Random distinctive values from a seeded generator (the paper's default pattern).

    Attributes:
        patch_size: patch side in pixels (1, 3, 5, 7, 9).
        colour: 3-channel values if True, grey if False.
        uniform: one value per patch (True) or an independent value per pixel (False).
    """

    patch_size: int = attrs.field(default=5, validator=_patch_size)
    colour: bool = True
    uniform: bool = False

    @property
    def channels(self) -> int:
        return 3 if self.colour else 1

    @property
    def needs_image(self) -> bool:
        return False

    def weights(self, hints: Hints, image: NDArray[np.float32] | None) -> NDArray[np.float32]:
        return np.broadcast_to(spatial_weights(self.patch_size)[:, None], (self.patch_size**2, len(hints)))

    def values(
        self,
        hints: Hints,
        image: NDArray[np.float32] | None,
        rng: np.random.Generator,
        hint: NDArray[np.int64],
        k: NDArray[np.int64],
    ) -> NDArray[np.float32]:
        n = len(hints)
        per = 1 if self.uniform else self.patch_size**2
        channels = self.channels
        # (the result first: the temporaries after it then free one contiguous region)
        out = np.empty((len(hint), channels), dtype=np.float32)
        draws = _uint8_draws(rng, per * n * channels)  # the values of every tap of every hint
        if _kernels is not None:  # one compiled pass (False: an index out of range, numpy's rules then)
            h64 = np.ascontiguousarray(hint, dtype=np.int64)
            if _kernels.gather_values(draws, h64, h64 if per == 1 else np.ascontiguousarray(k, dtype=np.int64), n,
                                      per, channels, out, worker_threads(out.size)):
                return out
        draws = draws.reshape(per * n, channels)
        if self.uniform:
            flat = hint
        else:
            flat = k * n
            flat += hint
        out[...] = np.take(draws, flat, axis=0)  # take: much faster than draws[flat]
        return out


@attrs.frozen
class RGBPattern:
    """The image's own colours: each patch pixel shows the RGB image at that pixel.

    Attributes:
        patch_size: patch side in pixels (1, 3, 5, 7, 9).
        uniform: paint the whole patch with the colour at the hint itself.
        grey: paint luminance (1 channel) instead of RGB.
    """

    patch_size: int = attrs.field(default=5, validator=_patch_size)
    uniform: bool = False
    grey: bool = False

    @property
    def channels(self) -> int:
        return 1 if self.grey else 3

    @property
    def needs_image(self) -> bool:
        return True

    def weights(self, hints: Hints, image: NDArray[np.float32] | None) -> NDArray[np.float32]:
        _need_image(image, "rgb")
        return np.broadcast_to(spatial_weights(self.patch_size)[:, None], (self.patch_size**2, len(hints)))

    def values(
        self,
        hints: Hints,
        image: NDArray[np.float32] | None,
        rng: np.random.Generator,
        hint: NDArray[np.int64],
        k: NDArray[np.int64],
    ) -> NDArray[np.float32]:
        img = _need_image(image, "rgb")
        if self.grey:
            img = luminance(img)[:, :, None]
        ys, xs = hints.y[hint].astype(np.int64), hints.x[hint].astype(np.int64)
        if not self.uniform:
            dy, dx = patch_offsets(self.patch_size)
            ys, xs = ys + dy[k], xs + dx[k]
        h, w = img.shape[:2]
        ys, xs = np.clip(ys, 0, h - 1), np.clip(xs, 0, w - 1)
        if img.flags.c_contiguous:  # whole pixels by flat index: much faster than img[ys, xs]
            ys *= w
            ys += xs
            return np.ascontiguousarray(np.take(img.reshape(h * w, -1), ys, axis=0), dtype=np.float32)
        return np.ascontiguousarray(img[ys, xs], dtype=np.float32)


@functools.lru_cache(maxsize=32)
def _adaptive_table(patch_size: int, sigma_xy: float, sigma_i: float, threshold: float) -> NDArray[np.float32]:
    """``table[k, diff]``, ``(P², 257)`` float32, read-only: tap ``k``'s adaptive weight at grey difference ``diff``.

    ``spatial(k) * intensity(diff)``, with taps not above the threshold at 0 and the hint
    itself always 1; ``diff`` 256 stands for "outside the image". The same for every frame,
    so it is computed once per setting.
    """
    dy, dx = patch_offsets(patch_size)
    lut = np.exp(-(np.arange(257, dtype=np.float64) ** 2) / (2.0 * sigma_i**2))
    lut[256] = 0.0
    table = spatial_weights(patch_size, sigma_xy).astype(np.float64)[:, None] * lut[None, :]
    table[table <= threshold] = 0.0
    table[(dy == 0) & (dx == 0), :] = 1.0  # the hint itself is always painted
    table32 = table.astype(np.float32)
    table32.flags.writeable = False
    return table32


@functools.lru_cache(maxsize=64)
def _sized(pattern: RandomPattern | RGBPattern, patch_size: int) -> RandomPattern | RGBPattern:
    """``pattern`` with ``patch_size`` (patterns are frozen and hashable: made once per setting)."""
    return attrs.evolve(pattern, patch_size=patch_size)


@attrs.frozen
class AdaptivePattern:
    """Patch shape adapted to the image (the paper's adaptive patch).

    A tap at offset ``(dx, dy)`` from hint ``c`` has weight
    ``W = exp(-(dx² + dy²) / (2 σxy²) - (I(p) - I(c))² / (2 σi²))`` on the 0..255 grey image
    ``I`` (rounded to integers); it is painted when ``W > threshold`` (the hint itself always
    is). Values come from ``values_from`` (random by default). The weight is a product of a
    spatial table and a 256-entry intensity lookup, so no ``exp`` is evaluated per tap.

    Attributes:
        patch_size: patch side in pixels (1, 3, 5, 7, 9; paper: 5).
        sigma_xy: spatial sigma, pixels (paper: 1).
        sigma_i: intensity sigma, grey levels 0..255 (paper: 1).
        threshold: paint taps with ``W > threshold`` (paper: 0.001).
        values_from: the pattern giving the values (its own patch size is ignored).
    """

    patch_size: int = attrs.field(default=5, validator=_patch_size)
    sigma_xy: float = attrs.field(default=1.0, converter=float)
    sigma_i: float = attrs.field(default=1.0, converter=float)
    threshold: float = attrs.field(default=0.001, converter=float)
    values_from: RandomPattern | RGBPattern = attrs.field(factory=RandomPattern)

    def __attrs_post_init__(self) -> None:
        for name in ("sigma_xy", "sigma_i"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise InputError(f"{name}: must be a finite number > 0, got {v!r}")
        if not (0 <= self.threshold < 1):
            raise InputError(f"threshold: must lie in [0, 1), got {self.threshold!r}")

    @property
    def channels(self) -> int:
        return self.values_from.channels

    @property
    def needs_image(self) -> bool:
        return True

    def weights(self, hints: Hints, image: NDArray[np.float32] | None) -> NDArray[np.float32]:
        img = _need_image(image, "adaptive")
        ps = self.patch_size
        r = ps // 2
        n = len(hints)
        dy, dx = patch_offsets(ps)
        table32 = _adaptive_table(ps, self.sigma_xy, self.sigma_i, self.threshold)
        if n == 0:  # (the same (P², 0) array as a gather of no taps always gave)
            return table32[np.arange(ps * ps)[:, None], np.zeros((ps * ps, 0), dtype=np.int16)]
        h, w = img.shape[:2]
        hy, hx = hints.y.astype(np.int64), hints.x.astype(np.int64)
        y0, y1 = max(int(hy.min()) - r, 0), min(int(hy.max()) + r + 1, h)
        if self._sparse(ps * ps * n, (y1 - y0) * w):
            if _kernels is not None:
                return self._weights_at_taps_native(img, hints, table32, ps)
            return self._weights_at_taps(img, hy, hx, table32, dy, dx)
        # Rounded 0..255 grey of the rows the patches reach (luminance works pixel by pixel, so a
        # band of whole rows gives the same values as the full image).
        grey = rounded_grey(img[y0:y1])
        if _kernels is not None:  # the same lookups in one compiled pass per offset
            weights = np.empty((ps * ps, n), dtype=np.float32)
            _kernels.adaptive_weights(np.ascontiguousarray(grey, dtype=np.uint8), y0, hints.y, hints.x, table32, ps,
                                      h, w, weights, worker_threads(weights.size))
            return weights
        # Grey on a grid padded by r (any value there: outside taps get weight 0 below). Tap k
        # of every hint is the grid shifted by k's offset, indexed at the hints' patch corners.
        wr = w + 2 * r
        gpad = np.zeros((y1 - y0 + 2 * r, wr), dtype=np.uint8)
        gpad[r : r + y1 - y0, r : r + w] = grey
        gpad = gpad.reshape(-1)
        corner = (hy - y0) * wr + hx
        shift = (dy.astype(np.int64) + r) * wr + (dx + r)
        # (1, n) rows: OpenCV would read a 1-D array of <= 4 elements as a scalar
        centre = np.take(gpad, corner + (r * wr + r)).reshape(1, n)
        out = np.empty((ps * ps, 1, n), dtype=np.float32)
        tap = np.empty((1, n), dtype=np.uint8)
        for k in range(ps * ps):
            np.take(gpad[shift[k] :], corner, out=tap[0])
            cv2.absdiff(tap, centre, dst=tap)  # |I(p) - I(c)|, exact in uint8
            cv2.LUT(tap, table32[k, :256], dst=out[k])  # table[k, diff]
        weights = out.reshape(ps * ps, n)
        # taps outside the image: only hints closer than r to the border have any
        border = np.flatnonzero((hy < r) | (hy >= h - r) | (hx < r) | (hx >= w - r))
        if border.size:
            by, bx = hy[border][None, :] + dy[:, None], hx[border][None, :] + dx[:, None]
            outside = (by < 0) | (by >= h) | (bx < 0) | (bx >= w)
            ob = weights[:, border]
            ob[outside] = 0.0  # table[k, 256]: never painted (the centre is always inside)
            weights[:, border] = ob
        return weights

    @staticmethod
    def _sparse(taps: int, band_pixels: int) -> bool:
        """Grey levels at the taps only (cost per hint) rather than of the whole band of rows."""
        return taps * 4 < band_pixels

    @staticmethod
    def _weights_at_taps_native(img: NDArray[np.float32], hints: Hints, table: NDArray[np.float32],
                                ps: int) -> NDArray[np.float32]:
        """`_weights_at_taps` with the gather and the lookups in the compiled loops (the same values).

        The tap pixels (clipped to the image) are gathered offset-major into one row, converted
        to grey levels by the same `rounded_grey` call, then looked up in ``table``.
        """
        h, w = img.shape[:2]
        p2, n = ps * ps, len(hints)
        img32 = np.ascontiguousarray(img, dtype=np.float32)
        channels = img32.shape[2]
        pixels = np.empty((p2 * n, channels), dtype=np.float32)
        _kernels.tap_pixels(img32, h, w, channels, hints.y, hints.x, ps, pixels)
        grey = rounded_grey(pixels.reshape(1, p2 * n, channels))
        out = np.empty((p2, n), dtype=np.float32)
        _kernels.tap_weights(np.ascontiguousarray(grey, dtype=np.uint8), hints.y, hints.x, table, ps, h, w, out)
        return out

    @staticmethod
    def _weights_at_taps(img: NDArray[np.float32], hy: NDArray[np.int64], hx: NDArray[np.int64],
                         table: NDArray[np.float32], dy: NDArray[np.int32], dx: NDArray[np.int32]) -> NDArray[np.float32]:
        """The same weights from the grey levels of the tap pixels alone (sparse hints).

        The tap pixels are gathered into one row and converted with the same calls as the
        band (the grey conversion is per pixel), so every grey level, hence every weight,
        is the same as the band's.
        """
        h, w = img.shape[:2]
        p2, n = dy.size, hy.size
        r = int(np.abs(dy).max())
        flat = (hy * w + hx)[None, :] + (dy.astype(np.int64) * w + dx)[:, None]  # (P², n) tap pixels
        # only hints closer than r to the border have taps outside the image (clipped here, weight 0 below)
        border = np.flatnonzero((hy < r) | (hy >= h - r) | (hx < r) | (hx >= w - r))
        outside = None
        if border.size:
            ty, tx = hy[border][None, :] + dy[:, None], hx[border][None, :] + dx[:, None]
            outside = (ty < 0) | (ty >= h) | (tx < 0) | (tx >= w)
            flat[:, border] = np.clip(ty, 0, h - 1) * w + np.clip(tx, 0, w - 1)
        pixels = np.take(np.ascontiguousarray(img, dtype=np.float32).reshape(h * w, -1), flat.reshape(-1), axis=0)
        grey = rounded_grey(pixels.reshape(1, p2 * n, -1)).reshape(p2, n)
        centre = grey[(dy == 0) & (dx == 0)]  # (1, n)
        diff = np.maximum(grey, centre) - np.minimum(grey, centre)  # |I(p) - I(c)|, exact (no wrap-around)
        index = diff.astype(np.intp)
        index += (np.arange(p2) * table.shape[1])[:, None]
        out = np.take(table, index)  # table[k, diff], a new (P², n) float32 array
        if outside is not None:
            ob = out[:, border]
            ob[outside] = 0.0  # table[k, 256]: never painted (the centre is always inside)
            out[:, border] = ob
        return out

    def values(
        self,
        hints: Hints,
        image: NDArray[np.float32] | None,
        rng: np.random.Generator,
        hint: NDArray[np.int64],
        k: NDArray[np.int64],
    ) -> NDArray[np.float32]:
        return _sized(self.values_from, self.patch_size).values(hints, image, rng, hint, k)
