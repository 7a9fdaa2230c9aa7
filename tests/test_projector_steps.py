"""The named steps of :meth:`VirtualPatternProjector.project`, each against the rule it implements.

The whole pair is checked against the oracle in ``test_projector_properties.py``; these tests
pin each step's own contract (small hand-made scenes whose answer follows from the rule in
the module documentation of :mod:`vpp4dc.projection.projector`).
"""

from __future__ import annotations

import numpy as np
import pytest

from vpp4dc.errors import InputError
from vpp4dc.geometry.hints import Hints
from vpp4dc.projection import projector as pj
from vpp4dc.projection.pattern import AdaptivePattern, RandomPattern
from vpp4dc.projection.projector import (
    MAX_PAIR_PIXELS,
    VirtualPatternProjector,
    foreground_masks,
    painted_taps,
    pair_padding,
    splat_contributions,
    winning_taps,
)

BACKENDS = [False] + ([True] if VirtualPatternProjector(backend="auto").native else [])


def _hints(ys, xs, ds, shape):
    return Hints(y=np.array(ys), x=np.array(xs), disparity=np.array(ds, dtype=np.float64), shape=shape)


def _taps(hints, pattern=None, image=None, seed=0):
    pattern = pattern or RandomPattern(patch_size=1)
    whint, wk = winning_taps(hints, np.asarray(pattern.weights(hints, image)), pattern.patch_size, native=False)
    return painted_taps(hints, pattern, image, np.random.default_rng(seed), whint, wk)


@pytest.mark.parametrize("native", BACKENDS)
def test_winning_taps_ties_go_to_the_nearer_then_the_later_hint(native):
    # Gaussian tap weights: the pixel between two hints two columns apart is a tie of weights
    hints = _hints([2, 2, 2], [2, 4, 6], [4.0, 9.0, 9.0], (5, 10))
    weights = np.asarray(RandomPattern(patch_size=3).weights(hints, None))
    whint, wk = winning_taps(hints, weights, 3, native=native)
    dy, dx = pj.patch_offsets(3)
    owner = {(int(hints.y[i] + dy[k]), int(hints.x[i] + dx[k])): int(i) for i, k in zip(whint, wk)}
    assert len(owner) == whint.size == 3 * 7  # one winner per painted pixel
    assert owner[(2, 2)] == 0 and owner[(2, 4)] == 1  # a centre (weight 1) beats a neighbour's tap
    assert owner[(2, 3)] == 1 and owner[(1, 3)] == 1  # equal weights: the nearer hint (d = 9) wins
    assert owner[(2, 5)] == 2 and owner[(3, 5)] == 2  # equal weights and disparities: the later hint
    # the order is (k, hint)
    assert np.all(np.diff(wk * 10 + whint) > 0)


def test_winning_taps_backends_agree_on_adaptive_weights():
    if len(BACKENDS) < 2:
        pytest.skip("the compiled loops are not built here")
    g = np.random.default_rng(3)
    image = g.integers(0, 256, (30, 40, 3)).astype(np.float32)
    flat = g.choice(30 * 40, 200, replace=False)
    hints = _hints(flat // 40, flat % 40, 20 * g.random(200), (30, 40))
    weights = np.asarray(AdaptivePattern(patch_size=7).weights(hints, image))
    a, b = winning_taps(hints, weights, 7, native=False), winning_taps(hints, weights, 7, native=True)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_painted_taps_are_at_the_hint_plus_the_offset():
    hints = _hints([0, 4], [0, 5], [1.5, 2.0], (5, 8))
    taps = _taps(hints, RandomPattern(patch_size=3))
    # taps outside the image are not painted: the corner hint keeps 4 of its 9, the other 6
    assert taps.y.size == 4 + 6
    assert ((taps.y >= 0) & (taps.y < 5) & (taps.x >= 0) & (taps.x < 8)).all()
    assert np.array_equal(taps.disparity, hints.disparity[taps.hint])
    assert (np.abs(taps.y - hints.y[taps.hint]) <= 1).all() and (np.abs(taps.x - hints.x[taps.hint]) <= 1).all()
    assert taps.values.shape == (10, 3) and taps.values.dtype == np.float32


def test_painted_taps_reject_values_of_the_wrong_shape():
    class Short(RandomPattern):
        def values(self, hints, image, rng, whint, wk):
            return np.zeros((whint.size - 1, 3), np.float32)

    hints = _hints([1], [1], [1.0], (3, 3))
    with pytest.raises(InputError, match="values of shape"):
        _taps(hints, Short(patch_size=1))


@pytest.mark.parametrize("splat", [True, False])
def test_pair_padding_follows_ceil_of_d_minus_x_then_the_divisor(splat):
    hints = _hints([0, 1], [1, 6], [4.25, 3.0], (3, 10))  # d - x = 3.25 and -3
    taps = _taps(hints)
    pad_left, hp, wp = pair_padding(taps, (3, 10), 8, pad=True, splat=splat)
    need = 4 if splat else 3  # ceil(3.25), or round(3.25)
    assert wp == 16 and pad_left == 6 and hp == 8  # 10 + need rounded up to 16, 3 rounded up to 8
    assert pair_padding(taps, (3, 10), 1, pad=True, splat=splat) == (need, 3, 10 + need)
    assert pair_padding(taps, (3, 10), 1, pad=False, splat=splat) == (0, 3, 10)


def test_pair_padding_refuses_a_pair_beyond_the_limit():
    hints = _hints([0], [0], [float(MAX_PAIR_PIXELS)], (2, 2))
    with pytest.raises(InputError, match="MAX_PAIR_PIXELS"):
        pair_padding(_taps(hints), (2, 2), 1, pad=True, splat=True)


def test_splat_contributions_split_the_weight_between_floor_and_ceil_columns():
    hints = _hints([0, 1, 1], [5, 5, 1], [1.25, 2.0, 3.0], (2, 8))
    taps = _taps(hints)
    wp, pad_left = 8, 0
    sp = splat_contributions(taps, pad_left, wp, 2 * wp, (0, 1), pad=False, splat=True)
    # without padding, the hint at x = 1 with d = 3 lands left of the image: dropped
    assert sp.d.size == 2 and set(sp.d.tolist()) == {1.25, 2.0}
    t = {float(d): (int(t0), float(b)) for d, t0, b in zip(sp.d, sp.t0, sp.beta)}
    assert t[1.25] == (0 * wp + 3, 0.75)  # t = 5 - 1.25 = 3.75
    assert t[2.0] == (1 * wp + 3, 0.0)
    assert np.array_equal(sp.touched[sp.cid0], sp.t0)
    assert sp.cid1 is not None and np.array_equal(sp.touched[sp.cid1], sp.t0 + sp.spl)
    assert sp.lidx.tolist() == [0 * wp + 5, 1 * wp + 5]  # the reference pixels of the drawn taps


def test_foreground_masks_keep_the_nearest_surface_and_what_is_within_the_margin():
    # three hints land on the same target pixel (row 0, column 2): d = 6, 5.5 and 2
    hints = _hints([0, 0, 0], [8, 7, 4], [6.0, 5.0, 2.0], (1, 10))
    taps = _taps(hints)
    sp = splat_contributions(taps, 0, 10, 10, (0, 0), pad=True, splat=True)
    assert sp.cid1 is None and np.unique(sp.cid0).size == 1  # integer targets: one pixel, floor columns only
    side = np.empty(sp.touched.size)
    chunks = [(slice(0, sp.d.size), np.empty(sp.d.size))]
    front0, front1 = foreground_masks(sp, 1.0, side, chunks)
    assert front1 is None
    assert dict(zip(sp.d.tolist(), front0.tolist())) == {6.0: True, 5.0: True, 2.0: False}
    front0, _ = foreground_masks(sp, 0.5, side, chunks)
    assert dict(zip(sp.d.tolist(), front0.tolist())) == {6.0: True, 5.0: False, 2.0: False}
    assert foreground_masks(sp, 10.0, side, chunks) == (None, None)  # everything is one surface


@pytest.mark.parametrize("backend", ["numpy", "auto"])
def test_the_steps_compose_into_project(backend):
    g = np.random.default_rng(7)
    image = g.integers(0, 256, (20, 30, 3)).astype(np.float32)
    flat = g.choice(600, 80, replace=False)
    hints = _hints(flat // 30, flat % 30, 25 * g.random(80), (20, 30))
    pattern = AdaptivePattern(patch_size=5)
    pair = VirtualPatternProjector(backend=backend).project(hints, pattern, image, np.random.default_rng(1), divisor=8)
    taps = _taps(hints, pattern, image, seed=1)  # the generator project was given
    pad_left, hp, wp = pair_padding(taps, (20, 30), 8, pad=True, splat=True)
    assert (pair.pad_left, *pair.padded_shape) == (pad_left, hp, wp)
    mask = np.zeros((hp, wp), bool)
    mask[taps.y, taps.x + pad_left] = True
    assert np.array_equal(pair.left_mask, mask)
    # steps 3-5 from the steps' outputs give the very pair project gives
    rows = (int(hints.y.min()) - 2, min(int(hints.y.max()) + 2, 19))
    again = VirtualPatternProjector(backend=backend).render(taps, len(hints), pad_left, (hp, wp), (20, 30), rows)
    for name in ("left", "right", "left_mask", "right_coverage", "occluded"):
        assert np.array_equal(getattr(again, name), getattr(pair, name)), name
