"""Property tests of the virtual-pattern projector.

The fast :class:`VirtualPatternProjector` (both backends: the compiled loops and numpy, which
give bit-identical pairs) is checked against the slow, loop-by-loop
:class:`ReferenceProjector` on random small scenes, and all against properties that follow
from the rules in :mod:`vpp4dc.projection.projector` without re-implementing them: exact reprojection
with integer disparities, the documented splat weights, occlusion (a nearer hint is never
overwritten), padding (no painted pixel is lost), determinism and that inputs stay untouched.
"""

from __future__ import annotations

import functools
import math
import shutil
from collections import defaultdict

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vpp4dc.errors import InputError
from vpp4dc.geometry.hints import Hints
from vpp4dc.projection import projector as projector_module
from vpp4dc.projection.pattern import (
    PATCH_SIZES,
    AdaptivePattern,
    RandomPattern,
    RGBPattern,
    patch_offsets,
)
from vpp4dc.projection.projector import VirtualPair, VirtualPatternProjector
from vpp4dc.projection.reference_projector import ReferenceProjector
from vpp4dc.validation import round_up

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])
NATIVE = functools.partial(VirtualPatternProjector, backend="auto")  # the compiled loops where built
NUMPY = functools.partial(VirtualPatternProjector, backend="numpy")
PROJECTORS = [NATIVE, NUMPY, ReferenceProjector]


# --------------------------------------------------------------------------- helpers
def _image(g: np.random.Generator, h: int, w: int, flat: bool) -> np.ndarray:
    """Random RGB, or few grey levels (equal adaptive weights, so weight ties happen)."""
    if flat:
        grey = g.integers(0, 3, size=(h, w, 1)) * 100
        return np.repeat(grey, 3, axis=2).astype(np.float32)
    return g.integers(0, 256, size=(h, w, 3)).astype(np.float32)


def _disparities(g: np.random.Generator, n: int, mode: str) -> np.ndarray:
    if mode == "int":
        return g.integers(1, 31, size=n).astype(np.float64)
    if mode == "half":  # β = 0.5 exactly: the floor column counts as the heavier one
        return g.integers(1, 61, size=n) / 2.0
    if mode == "eighth":
        return g.integers(1, 241, size=n) / 8.0
    if mode == "few":  # many equal disparities: ties go to the later hint
        return g.choice([1.0, 2.5, 7.0, 7.5, 30.0], size=n)
    if mode == "small":
        return 1.0 - g.random(n)  # (0, 1]
    return 30.0 - 30.0 * g.random(n)  # (0, 30]


def _patterns(patch_size: st.SearchStrategy[int]) -> st.SearchStrategy:
    random = st.builds(RandomPattern, patch_size=patch_size, colour=st.booleans(), uniform=st.booleans())
    rgb = st.builds(RGBPattern, patch_size=patch_size, uniform=st.booleans(), grey=st.booleans())
    adaptive = st.builds(
        AdaptivePattern,
        patch_size=patch_size,
        sigma_xy=st.sampled_from([1.0, 2.0]),
        sigma_i=st.sampled_from([1.0, 8.0, 60.0]),
        threshold=st.sampled_from([0.0, 0.001, 0.05]),
        values_from=st.sampled_from(
            [RandomPattern(), RandomPattern(colour=False, uniform=True), RGBPattern(), RGBPattern(grey=True)]
        ),
    )
    return st.one_of(random, rgb, adaptive)


ALL_PATTERNS = _patterns(st.sampled_from(PATCH_SIZES))

projector_options = st.fixed_dictionaries(
    {
        "fill": st.sampled_from([0.0, 37.5, 255.0]),
        "pad": st.booleans(),
        "occlusion": st.booleans(),
        "occlusion_margin": st.sampled_from([0.0, 1.0, 2.5]),
        "splat": st.booleans(),
    }
)
divisors = st.sampled_from([1, 2, 3, 8, 32])


def _assert_same_pair(fast: VirtualPair, ref: VirtualPair) -> None:
    assert fast.shape == ref.shape
    assert (fast.pad_left, fast.pad_bottom) == (ref.pad_left, ref.pad_bottom)
    assert fast.padded_shape == ref.padded_shape
    for name in ("left", "right", "right_coverage"):
        a, b = getattr(fast, name), getattr(ref, name)
        assert a.dtype == b.dtype == np.float32, name
        assert a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-4, err_msg=name)
    for name in ("left_mask", "occluded"):
        a, b = getattr(fast, name), getattr(ref, name)
        assert a.dtype == b.dtype == np.bool_, name
        np.testing.assert_array_equal(a, b, err_msg=name)


def _same_exactly(a: VirtualPair, b: VirtualPair) -> bool:
    return (
        (a.pad_left, a.pad_bottom, a.shape) == (b.pad_left, b.pad_bottom, b.shape)
        and all(
            np.array_equal(getattr(a, n), getattr(b, n))
            for n in ("left", "right", "left_mask", "right_coverage", "occluded")
        )
    )


# --------------------------------------------------------------------------- fast == reference
@st.composite
def scenes(draw):
    h = draw(st.integers(1, 24))
    w = draw(st.integers(1, 40))
    n = draw(st.integers(1, min(h * w, 60)))
    seed = draw(st.integers(0, 2**32 - 1))
    mode = draw(st.sampled_from(["int", "half", "eighth", "few", "small", "real"]))
    g = np.random.default_rng(seed)
    flat = g.choice(h * w, size=n, replace=False)  # random order, not raster order
    if draw(st.booleans()):  # make sure the corners are there
        corners = np.unique([0, w - 1, (h - 1) * w, h * w - 1])
        rest = flat[~np.isin(flat, corners)]
        flat = g.permutation(np.concatenate([corners, rest])[:n])
    hints = Hints(y=flat // w, x=flat % w, disparity=_disparities(g, flat.size, mode), shape=(h, w))
    image = _image(g, h, w, flat=draw(st.booleans()))
    return hints, image, seed


@settings(max_examples=150, **SETTINGS)
@given(scene=scenes(), pattern=ALL_PATTERNS, options=projector_options, divisor=divisors)
def test_fast_projector_equals_reference(scene, pattern, options, divisor):
    hints, image, seed = scene
    fast = VirtualPatternProjector(**options).project(hints, pattern, image, np.random.default_rng(seed), divisor=divisor)
    ref = ReferenceProjector(**options).project(hints, pattern, image, np.random.default_rng(seed), divisor=divisor)
    _assert_same_pair(fast, ref)


needs_native = pytest.mark.skipif(projector_module._kernels is None,
                                  reason="vpp4dc.projection._kernels is not built (no C compiler at install time)")


def test_the_compiled_loops_are_built_where_a_compiler_is():
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler here: vpp4dc uses its numpy projector")
    assert projector_module._kernels is not None, "vpp4dc.projection._kernels was not built although a C compiler is installed"


def _assert_native_equals_numpy(a: VirtualPair, b: VirtualPair) -> None:
    """The two backends give bit-identical pairs: padding, masks and every float.

    (The compiled loops add each target pixel's contributions in numpy's order: floor
    columns in contribution order, then ceil columns, then the two added.)
    """
    assert (a.pad_left, a.pad_bottom, a.shape) == (b.pad_left, b.pad_bottom, b.shape)
    for name in ("left", "right", "right_coverage", "left_mask", "occluded"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y), name


@needs_native
@settings(max_examples=200, **SETTINGS)
@given(scene=scenes(), pattern=ALL_PATTERNS, options=projector_options, divisor=divisors)
def test_native_backend_equals_numpy(scene, pattern, options, divisor):
    hints, image, seed = scene
    a = VirtualPatternProjector(backend="native", **options).project(
        hints, pattern, image, np.random.default_rng(seed), divisor=divisor)
    b = VirtualPatternProjector(backend="numpy", **options).project(
        hints, pattern, image, np.random.default_rng(seed), divisor=divisor)
    _assert_native_equals_numpy(a, b)


@needs_native
@pytest.mark.parametrize("pattern", [RandomPattern(patch_size=5), AdaptivePattern(), RGBPattern(patch_size=3),
                                     AdaptivePattern(patch_size=9, sigma_i=20.0, values_from=RGBPattern())])
@pytest.mark.parametrize("options", [{}, {"pad": False}, {"splat": False}, {"occlusion": False}, {"fill": 128.0},
                                     {"occlusion_margin": 0.0}])
def test_native_equals_numpy_on_a_dense_scene(pattern, options):
    """Thousands of hints with many occlusions, a frame larger than the hypothesis scenes."""
    g = np.random.default_rng(9)
    h, w = 120, 200
    d_map = np.where(g.random((h, w)) < 0.2, g.uniform(0.5, 60, (h, w)), 0.0)
    hints = Hints.from_disparity_map(d_map)
    image = _image(g, h, w, flat=False)
    a = VirtualPatternProjector(backend="native", **options).project(hints, pattern, image, np.random.default_rng(4), divisor=32)
    b = VirtualPatternProjector(backend="numpy", **options).project(hints, pattern, image, np.random.default_rng(4), divisor=32)
    _assert_native_equals_numpy(a, b)
    if options.get("occlusion", True):
        assert a.occluded.sum() > 50


def test_backend_option_is_checked(monkeypatch):
    with pytest.raises(InputError, match="backend: must be one of"):
        VirtualPatternProjector(backend="gpu")
    monkeypatch.setattr(projector_module, "_kernels", None)
    with pytest.raises(InputError, match="was not built here"):
        VirtualPatternProjector(backend="native")
    VirtualPatternProjector(backend="auto")  # falls back to numpy


@pytest.mark.parametrize(
    "pattern",
    [
        RandomPattern(patch_size=5),
        RandomPattern(patch_size=3, colour=False, uniform=True),
        RGBPattern(patch_size=5),
        RGBPattern(patch_size=3, uniform=True, grey=True),
        AdaptivePattern(patch_size=5, sigma_i=20.0),
        AdaptivePattern(patch_size=7, values_from=RGBPattern()),
    ],
)
def test_values_do_not_depend_on_the_taps_asked_for(pattern):
    """The reference asks ``values`` for its winners only; asking for every tap gives the same."""
    g = np.random.default_rng(3)
    h, w, n = 10, 14, 25
    flat = g.choice(h * w, size=n, replace=False)
    hints = Hints(y=flat // w, x=flat % w, disparity=g.uniform(1, 9, n), shape=(h, w))
    image = _image(g, h, w, flat=False)
    p2 = pattern.patch_size**2
    all_k, all_hint = np.divmod(np.arange(p2 * n, dtype=np.int64), n)
    everything = pattern.values(hints, image, np.random.default_rng(11), all_hint, all_k)
    pick = g.permutation(p2 * n)[: p2 * n // 3]
    some = pattern.values(hints, image, np.random.default_rng(11), all_hint[pick], all_k[pick])
    np.testing.assert_array_equal(some, everything[pick])


def test_reference_on_a_larger_scene():
    g = np.random.default_rng(5)
    h, w = 40, 64
    d_map = np.where(g.random((h, w)) < 0.12, g.uniform(0.5, 30, (h, w)), 0.0)
    hints = Hints.from_disparity_map(d_map)
    image = _image(g, h, w, flat=False)
    for pattern in (RandomPattern(patch_size=5), AdaptivePattern(patch_size=5, sigma_i=30.0)):
        fast = VirtualPatternProjector().project(hints, pattern, image, np.random.default_rng(1), divisor=32)
        ref = ReferenceProjector().project(hints, pattern, image, np.random.default_rng(1), divisor=32)
        _assert_same_pair(fast, ref)
        assert ref.occluded.any() and ref.left_mask.sum() > len(hints)


# --------------------------------------------------------------------------- tiled scenes
@st.composite
def tiled_scenes(draw, integer: bool):
    """Hints on a grid of pitch ``patch_size``: their patches tile the image without overlap,
    so every painted pixel belongs to a known hint (and has that hint's disparity)."""
    ps = draw(st.sampled_from(PATCH_SIZES))
    h = draw(st.integers(1, 24))
    w = draw(st.integers(1, 40))
    oy = draw(st.integers(0, min(ps, h) - 1))
    ox = draw(st.integers(0, min(ps, w) - 1))
    seed = draw(st.integers(0, 2**32 - 1))
    g = np.random.default_rng(seed)
    gy, gx = np.meshgrid(np.arange(oy, h, ps), np.arange(ox, w, ps), indexing="ij")
    gy, gx = gy.ravel(), gx.ravel()
    keep = g.random(gy.size) < draw(st.sampled_from([0.3, 0.7, 1.0]))
    keep[g.integers(gy.size)] = True
    order = g.permutation(int(keep.sum()))
    gy, gx = gy[keep][order], gx[keep][order]
    mode = draw(st.sampled_from(["int", "few"] if integer else ["half", "eighth", "small", "real"]))
    if integer and mode == "few":
        d = g.choice([3.0, 4.0, 5.0, 12.0, 13.0], size=gy.size)
    else:
        d = _disparities(g, gy.size, mode)
    hints = Hints(y=gy, x=gx, disparity=d, shape=(h, w))
    pattern = draw(_patterns(st.just(ps)))
    return hints, pattern, _image(g, h, w, flat=draw(st.booleans())), seed, (oy, ox)


def _painted_pixels(pair: VirtualPair, hints: Hints, ps: int, origin: tuple[int, int]):
    """``[(y, padded x, d, hint index)]`` of every painted pixel of a tiled scene."""
    r = ps // 2
    oy, ox = origin
    cell = {((int(y) - oy) // ps, (int(x) - ox) // ps): i for i, (y, x) in enumerate(zip(hints.y, hints.x))}
    out = []
    for y, xp in zip(*np.nonzero(pair.left_mask)):
        x = int(xp) - pair.pad_left
        key = ((int(y) - oy + r) // ps, (x - ox + r) // ps)
        assert key in cell, f"painted pixel {(int(y), x)} lies in no hint's patch"
        i = cell[key]
        assert abs(int(y) - int(hints.y[i])) <= r and abs(x - int(hints.x[i])) <= r
        out.append((int(y), int(xp), float(hints.disparity[i]), i))
    return out


def _rgb_source(pattern) -> RGBPattern | None:
    """The RGB pattern whose colours are painted, if the values are the image's own colours."""
    inner = pattern.values_from if isinstance(pattern, AdaptivePattern) else pattern
    return inner if isinstance(inner, RGBPattern) and not inner.grey else None


@settings(max_examples=120, **SETTINGS)
@given(
    scene=tiled_scenes(integer=True),
    fill=st.sampled_from([0.0, 200.0]),
    margin=st.sampled_from([0.0, 1.0, 2.5]),
    pad=st.booleans(),
    splat=st.booleans(),
    divisor=divisors,
)
def test_integer_disparities_reproject_exactly(scene, fill, margin, pad, splat, divisor):
    """With integer d every painted pixel lands with weight 1 on the target pixel x - d, and:

    * if it is the only front contribution there, the target shows exactly its value;
    * if several hints' pixels are in front (within the margin), the target shows their mean;
    * a pixel with a contribution nearer than ``d + margin`` in its target pixel is occluded
      and shows exactly the target's value (the nearer pattern is never overwritten);
    * target pixels that receive nothing are fill with coverage 0; the others have coverage 1.
    """
    hints, pattern, image, seed, origin = scene
    for cls in PROJECTORS:
        proj = cls(fill=fill, pad=pad, occlusion=True, occlusion_margin=margin, splat=splat)
        pair = proj.project(hints, pattern, image, np.random.default_rng(seed), divisor=divisor)
        painted = _painted_pixels(pair, hints, pattern.patch_size, origin)
        hp, wp = pair.padded_shape
        # every hint's own pixel is painted (the centre tap always wins) unless dropped off the left
        for y, x, d in zip(hints.y, hints.x, hints.disparity):
            assert pair.left_mask[y, x + pair.pad_left] == (pad or x + pair.pad_left - d >= 0)
        groups = defaultdict(list)
        for y, xp, d, _ in painted:
            q = xp - int(d)
            assert 0 <= q < wp
            groups[(y, q)].append((xp, d))
        for (y, q), members in groups.items():
            nearest = max(d for _, d in members)
            front = [xp for xp, d in members if d >= nearest - margin]
            for xp, d in members:
                in_front = d >= nearest - margin
                assert pair.occluded[y, xp] == (not in_front)
                if not in_front:
                    np.testing.assert_array_equal(pair.left[y, xp], pair.right[y, q])
            if len(front) == 1:
                np.testing.assert_array_equal(pair.right[y, q], pair.left[y, front[0]])
            else:
                mean = np.mean([pair.left[y, xp] for xp in front], axis=0)
                np.testing.assert_allclose(pair.right[y, q], mean, atol=1e-3)
            assert pair.right_coverage[y, q] == 1.0
        untouched = np.ones((hp, wp), dtype=bool)
        for y, q in groups:
            untouched[y, q] = False
        assert (pair.right_coverage[untouched] == 0).all()
        assert (pair.right[untouched] == np.float32(fill)).all()
        assert (pair.left[~pair.left_mask] == np.float32(fill)).all()
        src = _rgb_source(pattern)
        if src is not None:  # the painted colours are the image's own: check them independently
            for y, xp, _, i in painted:
                if not pair.occluded[y, xp]:
                    sy, sx = (hints.y[i], hints.x[i]) if src.uniform else (y, xp - pair.pad_left)
                    np.testing.assert_array_equal(pair.left[y, xp], image[sy, sx])


@settings(max_examples=80, **SETTINGS)
@given(scene=tiled_scenes(integer=False), pad=st.booleans(), splat=st.booleans(), divisor=divisors)
def test_padding_loses_no_painted_pixel(scene, pad, splat, divisor):
    hints, pattern, image, seed, origin = scene
    h, w = hints.shape
    for cls in PROJECTORS:
        pair = cls(pad=pad, splat=splat).project(hints, pattern, image, np.random.default_rng(seed), divisor=divisor)
        hp, wp = pair.padded_shape
        assert hp % divisor == 0 and wp % divisor == 0
        assert hp - pair.pad_bottom == h and wp - pair.pad_left == w
        assert pair.pad_bottom < divisor
        painted = _painted_pixels(pair, hints, pattern.patch_size, origin)
        assert painted or not pad
        if pad:
            # the smallest padding that keeps every painted pixel: P = ceil(max(d - x))
            need = [(d - (xp - pair.pad_left)) if splat else round(d - (xp - pair.pad_left)) for _, xp, d, _ in painted]
            assert wp == round_up(w + max(0, math.ceil(max(need))), divisor)
        for y, xp, d, _ in painted:
            t = xp - d
            if splat:  # both splat columns floor(t), floor(t) + 1 exist
                assert 0 <= t < wp - 1
                col = math.floor(t)
            else:  # the rounded column exists (t itself may be -0.5)
                col = round(t)
                assert 0 <= col < wp
            assert pair.right_coverage[y, col] > 0
        assert pair.crop(pair.left).shape == (h, w, pattern.channels)
        assert pair.crop(pair.right_coverage).shape == (h, w)
        np.testing.assert_array_equal(pair.crop(pair.pad(image)), image)
        visible = [pad or (x + pair.pad_left - d >= 0) for x, d in zip(hints.x, hints.disparity)]
        np.testing.assert_array_equal(pair.crop(pair.left_mask)[hints.y, hints.x], visible)
        with pytest.raises(InputError):
            pair.crop(np.zeros((hp + 1, wp)))


# --------------------------------------------------------------------------- isolated 1x1 hints
@settings(max_examples=120, **SETTINGS)
@given(
    h=st.integers(1, 24),
    w=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
    mode=st.sampled_from(["int", "half", "eighth", "small", "real"]),
    pattern=_patterns(st.just(1)),
    fill=st.sampled_from([0.0, 90.0, 255.0]),
    pad=st.booleans(),
    splat=st.booleans(),
    divisor=divisors,
)
def test_isolated_hints_splat_with_documented_weights(h, w, seed, mode, pattern, fill, pad, splat, divisor):
    """One 1x1 hint per row: nothing else reaches its target pixels, so with ``t = x + P - d``,
    ``c = floor(t)``, ``β = t - c`` the target shows ``(1-β)·v + β·fill`` at ``c`` and
    ``β·v + (1-β)·fill`` at ``c + 1`` (``v`` at ``round(t)`` without splatting). Without
    padding, a hint whose target falls left of the image is drawn in neither view."""
    g = np.random.default_rng(seed)
    ys = np.flatnonzero(g.random(h) < 0.8)
    if ys.size == 0:
        ys = np.array([h - 1])
    xs = g.integers(0, w, size=ys.size)
    xs[g.random(ys.size) < 0.3] = 0  # hints on the left border
    d = _disparities(g, ys.size, mode)
    hints = Hints(y=ys, x=xs, disparity=d, shape=(h, w))
    image = _image(g, h, w, flat=False)
    for cls in PROJECTORS:
        proj = cls(fill=fill, pad=pad, splat=splat)
        pair = proj.project(hints, pattern, image, np.random.default_rng(seed), divisor=divisor)
        hp, wp = pair.padded_shape
        need = (d - xs) if splat else np.rint(d - xs)
        expected_p = max(0, math.ceil(need.max())) if pad else 0
        assert wp == round_up(w + expected_p, divisor) and pair.pad_left == wp - w
        assert hp == round_up(h, divisor)
        fillv = np.float32(fill)
        for y in range(hp):
            if y not in set(ys.tolist()):
                assert (pair.right[y] == fillv).all() and (pair.right_coverage[y] == 0).all()
                assert not pair.left_mask[y].any()
        for y, x, dd in zip(ys, xs, d):
            xp = x + pair.pad_left
            t = xp - dd
            others = np.ones(wp, dtype=bool)
            if not pad and t < 0:
                assert not pair.left_mask[y].any()
            else:
                assert pair.left_mask[y].sum() == 1 and pair.left_mask[y, xp]
                assert not pair.occluded[y].any()
                v = pair.left[y, xp].astype(np.float64)
                src = _rgb_source(pattern)
                if src is not None:
                    np.testing.assert_array_equal(v, image[y, x])
                if splat:
                    c = math.floor(t)
                    beta = t - c
                    np.testing.assert_allclose(pair.right[y, c], (1 - beta) * v + beta * fill, atol=1e-3)
                    np.testing.assert_allclose(pair.right_coverage[y, c], 1 - beta, atol=1e-6)
                    others[c] = False
                    if beta > 0:
                        np.testing.assert_allclose(pair.right[y, c + 1], beta * v + (1 - beta) * fill, atol=1e-3)
                        np.testing.assert_allclose(pair.right_coverage[y, c + 1], beta, atol=1e-6)
                        others[c + 1] = False
                else:
                    c = round(t)
                    np.testing.assert_array_equal(pair.right[y, c], v)
                    assert pair.right_coverage[y, c] == 1.0
                    others[c] = False
            assert (pair.right[y, others] == fillv).all()
            assert (pair.right_coverage[y, others] == 0).all()
            assert (pair.left[y][~pair.left_mask[y]] == fillv).all()


# --------------------------------------------------------------------------- occlusion
OCCLUSION_PATTERNS = [
    RandomPattern(patch_size=3),
    RandomPattern(patch_size=3, colour=False, uniform=True),
    RGBPattern(patch_size=3),
    RGBPattern(patch_size=3, grey=True, uniform=True),
    AdaptivePattern(patch_size=3, sigma_i=30.0),
    AdaptivePattern(patch_size=3, sigma_i=30.0, values_from=RGBPattern()),
]


@pytest.mark.parametrize("cls", PROJECTORS)
@pytest.mark.parametrize("pattern", OCCLUSION_PATTERNS)
@pytest.mark.parametrize("near_first", [True, False])
@pytest.mark.parametrize("far_d", [16.0, 16.3, 15.6])
def test_far_hint_never_overwrites_a_near_one(cls, pattern, near_first, far_d):
    """A far hint 4 px left of a near one (d 20) projects onto the near hint's target pixels."""
    g = np.random.default_rng(8)
    h, w = 12, 40
    image = _image(g, h, w, flat=False)
    near, far = (5, 25, 20.0), (5, 21, far_d)
    spec = [near, far] if near_first else [far, near]
    hints = Hints(y=[s[0] for s in spec], x=[s[1] for s in spec], disparity=[s[2] for s in spec], shape=(h, w))
    pair = cls(occlusion_margin=1.0).project(hints, pattern, image, np.random.default_rng(2))
    p = pair.pad_left
    assert pair.occluded[5, 21 + p] and not pair.occluded[5, 25 + p]  # the centres always are/aren't
    dys, dxs = patch_offsets(3)
    for dy, dx in zip(dys, dxs):
        y = 5 + dy
        xn, xf = 25 + p + dx, 21 + p + dx
        q = xn - 20  # where the near pixel lands
        if pair.left_mask[y, xn]:
            assert not pair.occluded[y, xn]
            np.testing.assert_array_equal(pair.right[y, q], pair.left[y, xn])  # near value, exactly
        if not pair.left_mask[y, xf]:
            continue
        t = xf - far_d
        c = math.floor(t)
        beta = t - c
        heavier = c if beta <= 0.5 else c + 1
        near_lands = {25 + p + k - 20 for k in (-1, 0, 1) if pair.left_mask[y, 25 + p + k]}
        assert pair.occluded[y, xf] == (heavier in near_lands)
        if heavier in near_lands:  # shows what the target shows at t: the near pattern
            shown = (1 - beta) * pair.right[y, c].astype(np.float64) + beta * pair.right[y, c + 1]
            np.testing.assert_allclose(pair.left[y, xf], shown, atol=1e-3)
            if beta == 0:
                np.testing.assert_array_equal(pair.left[y, xf], pair.left[y, heavier + 20])


@pytest.mark.parametrize("cls", PROJECTORS)
@pytest.mark.parametrize("margin, blended", [(1.0, True), (0.5, False)])
def test_occlusion_margin_separates_surfaces(cls, margin, blended):
    """Two 1x1 hints landing on the same target pixel with d 11 and 10: within the margin they
    are one surface (blended, neither occluded); beyond it the nearer one wins outright."""
    hints = Hints(y=[2, 2], x=[20, 19], disparity=[11.0, 10.0], shape=(4, 30))
    pair = cls(occlusion_margin=margin).project(hints, RandomPattern(patch_size=1), None, np.random.default_rng(4))
    p = pair.pad_left
    near, far, q = pair.left[2, 20 + p], pair.left[2, 19 + p], 9 + p
    if blended:
        assert not pair.occluded.any()
        np.testing.assert_allclose(pair.right[2, q], (near.astype(np.float64) + far) / 2, atol=1e-3)
    else:
        assert pair.occluded[2, 19 + p] and not pair.occluded[2, 20 + p]
        np.testing.assert_array_equal(pair.right[2, q], near)
        np.testing.assert_array_equal(far, near)
    assert pair.right_coverage[2, q] == 1.0


@pytest.mark.parametrize("cls", PROJECTORS)
def test_without_occlusion_everything_blends(cls):
    hints = Hints(y=[2, 2], x=[20, 16], disparity=[11.0, 7.0], shape=(4, 30))
    pair = cls(occlusion=False).project(hints, RandomPattern(patch_size=1), None, np.random.default_rng(4))
    p = pair.pad_left
    assert not pair.occluded.any()
    mean = (pair.left[2, 20 + p].astype(np.float64) + pair.left[2, 16 + p]) / 2
    np.testing.assert_allclose(pair.right[2, 9 + p], mean, atol=1e-3)


@pytest.mark.parametrize("cls", PROJECTORS)
@pytest.mark.parametrize(
    "d0, d1, winner",
    [(5.0, 3.0, 0), (3.0, 5.0, 1), (4.0, 4.0, 1)],  # equal weights: nearer hint, then the later one
)
@pytest.mark.parametrize("swap", [False, True])
def test_weight_ties_go_to_the_nearer_then_later_hint(cls, d0, d1, winner, swap):
    """Hints two columns apart: the pixel between them is an equal-weight tap of both patches."""
    image = np.zeros((3, 12, 3), np.float32)
    image[1, 4], image[1, 6] = (10, 20, 30), (200, 100, 50)
    spec = [(4, d0), (6, d1)]
    if swap:  # hint order (not position) decides the last tie
        spec, winner = spec[::-1], (1 - winner if d0 != d1 else winner)
    hints = Hints(y=[1, 1], x=[s[0] for s in spec], disparity=[s[1] for s in spec], shape=(3, 12))
    pair = cls(occlusion=False).project(hints, RGBPattern(patch_size=3, uniform=True), image, np.random.default_rng(0))
    np.testing.assert_array_equal(pair.left[1, 5 + pair.pad_left], image[1, spec[winner][0]])


@pytest.mark.parametrize("cls", PROJECTORS)
def test_half_beta_counts_the_floor_column_as_heavier(cls):
    """β = 0.5: the far pixel's floor column is free, its ceil column is taken by a nearer hint;
    the floor column counts as the heavier one, so the far pixel is not occluded."""
    hints = Hints(y=[0, 0], x=[20, 10], disparity=[12.0, 2.5], shape=(1, 24))  # t = 8 and 7.5
    pair = cls().project(hints, RandomPattern(patch_size=1), None, np.random.default_rng(0))
    p = pair.pad_left
    assert not pair.occluded.any()
    np.testing.assert_array_equal(pair.right[0, 8 + p], pair.left[0, 20 + p])  # near wins column 8
    np.testing.assert_allclose(pair.right[0, 7 + p], 0.5 * pair.left[0, 10 + p].astype(np.float64), atol=1e-3)


# --------------------------------------------------------------------------- determinism, inputs
@pytest.mark.parametrize("cls", PROJECTORS)
@pytest.mark.parametrize(
    "pattern", [RandomPattern(patch_size=3), RandomPattern(patch_size=5, colour=False), AdaptivePattern(sigma_i=40.0)]
)
def test_same_seed_same_pair_other_seed_other_values(cls, pattern):
    g = np.random.default_rng(9)
    h, w = 16, 24
    flat = g.choice(h * w, size=30, replace=False)
    hints = Hints(y=flat // w, x=flat % w, disparity=g.uniform(0.5, 20, 30), shape=(h, w))
    image = _image(g, h, w, flat=False)
    proj = cls()
    a = proj.project(hints, pattern, image, np.random.default_rng(123), divisor=8)
    b = proj.project(hints, pattern, image, np.random.default_rng(123), divisor=8)
    c = proj.project(hints, pattern, image, np.random.default_rng(124), divisor=8)
    assert _same_exactly(a, b)
    np.testing.assert_array_equal(a.left_mask, c.left_mask)  # the layout does not depend on the seed
    assert not np.array_equal(a.left, c.left)
    assert not np.array_equal(a.right, c.right)


@pytest.mark.parametrize("cls", PROJECTORS)
@pytest.mark.parametrize("pattern", [RandomPattern(patch_size=5), RGBPattern(patch_size=3), AdaptivePattern()])
def test_inputs_are_not_modified(cls, pattern):
    g = np.random.default_rng(10)
    h, w = 12, 20
    flat = g.choice(h * w, size=25, replace=False)
    y, x, d = flat // w, flat % w, g.uniform(0.5, 25, 25)
    hints = Hints(y=y, x=x, disparity=d, shape=(h, w))
    image = _image(g, h, w, flat=False)
    image_before = image.copy()
    frozen = image.copy()
    frozen.setflags(write=False)  # an in-place write would raise
    pair = cls(fill=30.0).project(hints, pattern, frozen, np.random.default_rng(0), divisor=4)
    cls(fill=30.0).project(hints, pattern, image, np.random.default_rng(0), divisor=4)
    np.testing.assert_array_equal(image, image_before)
    np.testing.assert_array_equal(hints.y, y)
    np.testing.assert_array_equal(hints.x, x)
    np.testing.assert_array_equal(hints.disparity, d)
    assert hints.shape == (h, w)
    assert not np.shares_memory(pair.left, frozen) and not np.shares_memory(pair.right, frozen)


@pytest.mark.parametrize("cls", PROJECTORS)
def test_invalid_arguments_are_rejected(cls):
    hints = Hints(y=[1], x=[1], disparity=[2.0], shape=(4, 5))
    with pytest.raises(InputError):
        cls().project(hints, RandomPattern(patch_size=1), None, np.random.default_rng(0), divisor=0)
    with pytest.raises(InputError):
        cls().project(hints, RGBPattern(patch_size=1), np.zeros((4, 6, 3), np.float32), np.random.default_rng(0))
    with pytest.raises(InputError):
        cls(fill=256.0)
    with pytest.raises(InputError):
        cls(occlusion_margin=-1.0)


# --------------------------------------------------------------------------- edge cases


@pytest.mark.parametrize("cls", [VirtualPatternProjector, ReferenceProjector])
def test_no_hints_gives_an_empty_pair(cls):
    hints = Hints(y=[], x=[], disparity=[], shape=(3, 5))
    pair = cls(fill=12.0).project(hints, RandomPattern(patch_size=3), None, np.random.default_rng(0), divisor=4)
    assert pair.padded_shape == (4, 8) and pair.pad_left == 3 and pair.pad_bottom == 1
    assert not pair.left_mask.any() and not pair.occluded.any()
    assert (pair.left == 12.0).all() and (pair.right == 12.0).all() and (pair.right_coverage == 0).all()


@pytest.mark.parametrize("row", [0, 1])
@pytest.mark.parametrize("cls", [VirtualPatternProjector, ReferenceProjector])
def test_padding_when_d_minus_x_is_just_above_an_integer(cls, row):
    """``d - x = 3 + 2**-40``: the documented ``P = ceil(max(d - x))`` is 4, so ``t = 1 - 2**-40``."""
    d = 3.0 + 2.0**-40
    hints = Hints(y=[row], x=[0], disparity=[d], shape=(3, 6))
    pair = cls().project(hints, RandomPattern(patch_size=1), None, np.random.default_rng(0))
    assert pair.pad_left == 4
    cov = pair.right_coverage
    assert cov[row, 0] == pytest.approx(2.0**-40, abs=1e-15) and cov[row, 1] == pytest.approx(1.0)
    assert cov.sum() == pytest.approx(1.0) and not np.delete(cov, row, axis=0).any()
