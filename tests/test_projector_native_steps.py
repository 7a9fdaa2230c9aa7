"""The compiled helpers of the projector's steps (issue 21, second round) against numpy.

``_kernels.gather_values``, ``adaptive_weights``, ``tap_pixels``, ``tap_weights``,
``tap_positions`` and ``padding_extreme``, the four-hints-at-a-time listing in ``winners``, and
the faster draws of the random pattern (`_uint8_draws`): each must give exactly what the
numpy code gives (the patterns and steps are run with ``_kernels`` set to None for that), and
the random values must stay the stream numpy's uint8 draws give, with the generator left in
the same state, so that a seed keeps giving the same pattern.
"""

from __future__ import annotations

import numpy as np
import pytest

from vpp4dc.geometry.hints import Hints
from vpp4dc.projection import pattern as pt
from vpp4dc.projection import projector as pj
from vpp4dc.projection.pattern import PATCH_SIZES, AdaptivePattern, RandomPattern, RGBPattern
from vpp4dc.projection.projector import PaintedTaps, painted_taps, pair_padding, winning_taps

pytestmark = pytest.mark.skipif(pj._kernels is None, reason="vpp4dc.projection._kernels is not built")

BIT_GENERATORS = [np.random.PCG64, np.random.PCG64DXSM, np.random.SFC64, np.random.Philox, np.random.MT19937]


def _scene(seed: int, n: int, h: int = 40, w: int = 70, *, shuffle: bool = False):
    g = np.random.default_rng(seed)
    flat = np.sort(g.choice(h * w, size=min(n, h * w), replace=False))
    if shuffle:
        g.shuffle(flat)
    d = np.where(g.random(flat.size) < 0.3, g.uniform(15, 30, flat.size), g.uniform(0.1, 6, flat.size))
    image = g.integers(0, 256, (h, w, 3)).astype(np.float32)
    if seed % 2:  # few grey levels: many equal weights
        image = np.repeat(g.integers(0, 3, (h, w, 1)) * 100, 3, axis=2).astype(np.float32)
    return Hints(y=flat // w, x=flat % w, disparity=d, shape=(h, w)), image


@pytest.fixture
def numpy_only(monkeypatch):
    """Run the patterns and steps without the compiled helpers (their numpy code)."""

    def disable():
        monkeypatch.setattr(pt, "_kernels", None)
        monkeypatch.setattr(pj, "_kernels", None)

    return disable


@pytest.mark.parametrize("bit_generator", BIT_GENERATORS)
@pytest.mark.parametrize("before", ["fresh", "u32", "u32x2", "u64", "u8"])
def test_uint8_draws_are_numpys_stream_and_state(bit_generator, before):
    for count in (0, 1, 3, 4, 5, 1023, 1025, 65535, 65536, 65537, 65539, 65541, 200001, 200003):
        a, b = np.random.Generator(bit_generator(11)), np.random.Generator(bit_generator(11))
        for g in (a, b):  # leave a 32-bit half kept (or not) before the draws
            if before == "u32":
                g.integers(0, 2**32, 1, dtype=np.uint32)
            elif before == "u32x2":
                g.integers(0, 2**32, 2, dtype=np.uint32)
            elif before == "u64":
                g.integers(0, 2**64, 1, dtype=np.uint64)
            elif before == "u8":
                g.integers(0, 256, 7, dtype=np.uint8)
        expected = a.integers(0, 256, size=count, dtype=np.uint8)
        got = pt._uint8_draws(b, count)
        assert got.dtype == np.uint8 and np.array_equal(got, expected), count
        sa, sb = a.bit_generator.state, b.bit_generator.state
        if not sa.get("has_uint32", 1):  # no 32-bit half kept: the value of the (unused) half may differ
            sa.pop("uinteger")
            sb.pop("uinteger")
        assert repr(sa) == repr(sb), count
        assert a.integers(0, 2**32, 3, dtype=np.uint32).tolist() == b.integers(0, 2**32, 3, dtype=np.uint32).tolist()
        assert a.random(3).tolist() == b.random(3).tolist()


@pytest.mark.parametrize("pattern", [RandomPattern(), RandomPattern(colour=False), RandomPattern(uniform=True),
                                     RandomPattern(patch_size=1), RandomPattern(patch_size=9, uniform=True,
                                                                                 colour=False)])
def test_random_values_equal_numpy(pattern, numpy_only):
    hints, _ = _scene(1, 900)
    n, p2 = len(hints), pattern.patch_size**2
    g = np.random.default_rng(4)
    hint, k = g.integers(0, n, 5000), g.integers(0, p2, 5000)
    native = [pattern.values(hints, None, np.random.default_rng(s), hint, k) for s in range(3)]
    # out of range (negative indices wrap in numpy): the compiled pass declines, numpy's rules apply
    odd = pattern.values(hints, None, np.random.default_rng(0), np.array([-1, 0]), np.array([0, -1]))
    numpy_only()
    for s in range(3):
        expected = pattern.values(hints, None, np.random.default_rng(s), hint, k)
        assert native[s].dtype == expected.dtype == np.float32 and np.array_equal(native[s], expected)
    assert np.array_equal(odd, pattern.values(hints, None, np.random.default_rng(0), np.array([-1, 0]),
                                              np.array([0, -1])))


def test_gather_values_checks():
    k = pj._kernels
    draws = np.arange(30, dtype=np.uint8)
    out = np.empty((2, 3), np.float32)
    assert k.gather_values(draws, np.array([0, 4]), np.array([1, 0]), 5, 2, 3, out, 1)
    assert out.tolist() == [[15, 16, 17], [12, 13, 14]]
    assert not k.gather_values(draws, np.array([5, 0]), np.array([0, 0]), 5, 2, 3, out, 1)  # hint out of range
    assert not k.gather_values(draws, np.array([0, 0]), np.array([2, 0]), 5, 2, 3, out, 1)  # offset out of range
    with pytest.raises(ValueError, match="fewer draws"):
        k.gather_values(draws[:29], np.array([0]), np.array([0]), 5, 2, 3, out[:1], 1)


@pytest.mark.parametrize("patch_size", PATCH_SIZES)
def test_adaptive_weights_equal_numpy(patch_size, numpy_only):
    cases = []
    for seed in range(8):
        for n in (1, 2, 3, 40, 301, 2800):  # few hints: the taps' own grey levels; many: the band of rows
            hints, image = _scene(seed, n, shuffle=seed % 3 == 0)
            pattern = AdaptivePattern(patch_size=patch_size, sigma_i=(1.0, 25.0)[seed % 2],
                                      threshold=(0.001, 0.0, 0.05)[seed % 3])
            cases.append((pattern, hints, image, pattern.weights(hints, image)))
    numpy_only()
    for pattern, hints, image, native in cases:
        expected = pattern.weights(hints, image)
        assert native.dtype == expected.dtype == np.float32 and np.array_equal(native, expected), (pattern, len(hints))


def test_adaptive_weight_kernels_refuse_bad_rows():
    k = pj._kernels
    table = pt._adaptive_table(3, 1.0, 1.0, 0.001)
    grey = np.zeros((4, 10), np.uint8)  # rows 2..5 of a 10x10 image
    y, x = np.array([3, 8], np.int32), np.array([4, 4], np.int32)
    with pytest.raises(ValueError, match="outside the grey rows"):
        k.adaptive_weights(grey, 2, y, x, table, 3, 10, 10, np.empty((9, 2), np.float32), 2)
    with pytest.raises(ValueError, match="whole rows"):
        k.adaptive_weights(grey, 8, y[:1], x[:1], table, 3, 10, 10, np.empty((9, 1), np.float32), 2)
    with pytest.raises(ValueError, match="outside the grey rows"):  # a tap inside the image, below the rows
        k.adaptive_weights(grey, 2, np.array([5], np.int32), x[:1], table, 3, 10, 10, np.empty((9, 1), np.float32), 2)
    out = np.full((9, 1), 7.0, np.float32)
    k.adaptive_weights(grey, 0, np.array([0], np.int32), np.array([0], np.int32), table, 3, 10, 10, out, 1)
    assert out[[0, 1, 2, 3, 6], 0].tolist() == [0.0] * 5  # taps above the image or left of it
    assert out[4, 0] == 1.0 and out[8, 0] == table[8, 0]


@pytest.mark.parametrize("shuffle", [False, True])
def test_painted_taps_and_padding_equal_numpy(shuffle, numpy_only):
    cases = []
    for seed in range(6):
        for n in (1, 5, 300, 2800):
            hints, image = _scene(seed, n, shuffle=shuffle)
            for pattern in (AdaptivePattern(), RandomPattern(patch_size=3), RGBPattern(patch_size=7)):
                weights = np.asarray(pattern.weights(hints, image))
                whint, wk = winning_taps(hints, weights, pattern.patch_size, native=True)
                taps = painted_taps(hints, pattern, image, np.random.default_rng(seed), whint, wk)
                pads = [pair_padding(taps, hints.shape, d, pad=p, splat=s) for d in (1, 16) for p in (True, False)
                        for s in (True, False)]
                cases.append((hints, image, pattern, whint, wk, taps, pads, seed))
    numpy_only()
    for hints, image, pattern, whint, wk, taps, pads, seed in cases:
        expected = painted_taps(hints, pattern, image, np.random.default_rng(seed), whint, wk)
        for name in ("y", "x", "disparity", "values", "hint"):
            a, b = getattr(taps, name), getattr(expected, name)
            assert a.dtype == b.dtype and np.array_equal(a, b), name
        assert pads == [pair_padding(expected, hints.shape, d, pad=p, splat=s) for d in (1, 16) for p in (True, False)
                        for s in (True, False)]


def test_tap_positions_and_padding_extreme_checks():
    k = pj._kernels
    hy, hx, hd = np.array([1, 5], np.int32), np.array([2, 0], np.int32), np.array([1.5, 3.0])
    py, px, pd = np.empty(2, np.int32), np.empty(2, np.int32), np.empty(2)
    assert k.tap_positions(hy, hx, hd, np.array([1, 0]), np.array([0, 8]), 3, py, px, pd, 1)
    assert py.tolist() == [4, 2] and px.tolist() == [-1, 3] and pd.tolist() == [3.0, 1.5]
    assert not k.tap_positions(hy, hx, hd, np.array([2, 0]), np.array([0, 0]), 3, py, px, pd, 1)
    assert not k.tap_positions(hy, hx, hd, np.array([0, 0]), np.array([9, 0]), 3, py, px, pd, 1)
    px, pd = np.array([0, 3, 10], np.int32), np.array([2.5, 7.25, 1.0])
    assert k.padding_extreme(px, pd, 0, 0) == 4.25
    assert k.padding_extreme(px, np.array([2.5, 7.5, 1.0]), 1, 0) == 4.0  # rint(4.5): half to even
    assert k.padding_extreme(px, pd, 2, 5) == 0.75  # min((px + 5) - pd)
    with pytest.raises(ValueError, match="at least one pixel"):
        k.padding_extreme(px[:0], pd[:0], 0, 0)
    # odd taps (other dtypes) take numpy's path in pair_padding
    taps = PaintedTaps(np.zeros(3, np.int64), px.astype(np.int64), pd, np.zeros((3, 1), np.float32), np.zeros(3, np.int64))
    assert pair_padding(taps, (4, 12), 1, pad=True, splat=True) == (5, 4, 17)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7, 301])
def test_winners_four_at_a_time_with_odd_weights(n):
    """The vectorised listing (float32 weights) on counts that leave a tail, with NaN, negative,
    tiny and large weights: numpy's winners."""
    g = np.random.default_rng(n)
    for seed in range(4):
        hints, _ = _scene(seed + 10 * n, n)
        weights = g.random((25, len(hints))).astype(np.float32)
        weights[g.random(weights.shape) < 0.3] = 0.0
        weights[g.random(weights.shape) < 0.05] = np.nan
        weights[g.random(weights.shape) < 0.05] = -1.0
        weights[g.random(weights.shape) < 0.05] = 2.0**-21  # rounds to 0: not painted
        weights[g.random(weights.shape) < 0.05] = 3.0 * 2.0**-21  # rounds to 2 (half to even)
        weights[g.random(weights.shape) < 0.05] = 2047.0
        a = winning_taps(hints, weights, 5, native=True)
        b = winning_taps(hints, weights, 5, native=False)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    weights[0, -1] = 2048.0
    with pytest.raises(ValueError, match="below 2048"):
        winning_taps(hints, weights, 5, native=True)
    a = winning_taps(hints, np.zeros_like(weights), 5, native=True)  # the grid is clean after the refusal
    assert a[0].size == 0
