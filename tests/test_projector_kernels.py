"""The compiled loops of the projector (``vpp4dc/projection/_kernels.c``) against the numpy backend.

Each entry point (``winners``, ``render``) must give exactly what numpy gives, bit for bit, on
random scenes: occlusions, sub-pixel and integer disparities, ties, 0 / 1 / many hints, hints
in raster order (the render's cursor-per-run path) and shuffled (its counting-sort path),
padding and splatting on and off, grey and colour values, every patch size; and refuse
inputs they cannot handle instead of writing out of bounds.
"""

from __future__ import annotations

import numpy as np
import pytest

from vpp4dc.errors import InputError
from vpp4dc.geometry.hints import Hints
from vpp4dc.projection import projector as pj
from vpp4dc.projection import threads as threads_module
from vpp4dc.projection.pattern import PATCH_SIZES, AdaptivePattern, RandomPattern, RGBPattern
from vpp4dc.projection.projector import VirtualPatternProjector, painted_taps, pair_padding, winning_taps

pytestmark = pytest.mark.skipif(pj._kernels is None, reason="vpp4dc.projection._kernels is not built")

PLANES = ("left", "right", "right_coverage", "left_mask", "occluded")


def _scene(seed: int, n: int, *, shuffle: bool, h: int = 40, w: int = 70, mode: str = "real"):
    """``n`` hints on an ``(h, w)`` image with a random RGB image, optionally not in raster order."""
    g = np.random.default_rng(seed)
    flat = np.sort(g.choice(h * w, size=min(n, h * w), replace=False))
    if shuffle:
        g.shuffle(flat)
    k = flat.size
    if mode == "int":
        d = g.integers(1, 25, k).astype(np.float64)
    elif mode == "few":  # equal disparities: ties between hints
        d = g.choice([1.0, 2.5, 7.0, 7.25], k)
    else:  # sub-pixel, with near and far layers: occlusions
        d = np.where(g.random(k) < 0.3, g.uniform(15, 30, k), g.uniform(0.1, 6, k))
    image = g.integers(0, 256, (h, w, 3)).astype(np.float32)
    if seed % 3 == 0:  # few grey levels: equal adaptive weights
        image = np.repeat(g.integers(0, 3, (h, w, 1)) * 100, 3, axis=2).astype(np.float32)
    return Hints(y=flat // w, x=flat % w, disparity=d, shape=(h, w)), image


OPTIONS = [{}, {"pad": False}, {"splat": False}, {"occlusion": False}, {"fill": 37.5}, {"occlusion_margin": 0.0},
           {"pad": False, "splat": False, "fill": 255.0}]
PATTERNS = [AdaptivePattern(), RandomPattern(patch_size=3), RandomPattern(patch_size=7, colour=False),
            RGBPattern(patch_size=1), AdaptivePattern(patch_size=9, sigma_i=20.0, values_from=RGBPattern(grey=True))]


@pytest.mark.parametrize("n", [0, 1, 2, 40, 600, 2800])
@pytest.mark.parametrize("shuffle", [False, True])
@pytest.mark.parametrize("options", OPTIONS)
def test_native_pairs_equal_numpy_bit_for_bit(n, shuffle, options):
    for seed, pattern in enumerate(PATTERNS):
        hints, image = _scene(seed + 10 * n, n, shuffle=shuffle, mode=("real", "int", "few")[seed % 3])
        for divisor in (1, 16):
            a = VirtualPatternProjector(backend="native", **options).project(
                hints, pattern, image, np.random.default_rng(seed), divisor=divisor)
            b = VirtualPatternProjector(backend="numpy", **options).project(
                hints, pattern, image, np.random.default_rng(seed), divisor=divisor)
            assert (a.pad_left, a.pad_bottom) == (b.pad_left, b.pad_bottom)
            for name in PLANES:
                x, y = getattr(a, name), getattr(b, name)
                assert x.dtype == y.dtype and np.array_equal(x, y), (name, seed, pattern)


def test_dense_scene_has_occlusions_and_both_render_paths():
    """A dense scene: many occluded pixels; raster-ordered hints (cursor per run) and shuffled (sort)."""
    g = np.random.default_rng(5)
    h, w = 90, 160
    d_map = np.where(g.random((h, w)) < 0.3, np.where(g.random((h, w)) < 0.5, g.uniform(20, 40, (h, w)),
                                                      g.uniform(0.5, 5, (h, w))), 0.0)
    ordered = Hints.from_disparity_map(d_map)
    perm = g.permutation(len(ordered))
    shuffled = Hints(y=ordered.y[perm], x=ordered.x[perm], disparity=ordered.disparity[perm], shape=(h, w))
    image = g.integers(0, 256, (h, w, 3)).astype(np.float32)
    for hints in (ordered, shuffled):
        a = VirtualPatternProjector(backend="native").project(hints, AdaptivePattern(), image, np.random.default_rng(1))
        b = VirtualPatternProjector(backend="numpy").project(hints, AdaptivePattern(), image, np.random.default_rng(1))
        assert a.occluded.sum() > 100
        for name in PLANES:
            assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("patch_size", PATCH_SIZES)
@pytest.mark.parametrize("shuffle", [False, True])
def test_winners_equal_numpy(patch_size, shuffle):
    for seed in range(6):
        hints, image = _scene(seed, 300, shuffle=shuffle, mode=("real", "few", "int")[seed % 3])
        for pattern in (AdaptivePattern(patch_size=patch_size, threshold=(0.0, 0.001, 0.05)[seed % 3]),
                        RandomPattern(patch_size=patch_size)):
            weights = np.asarray(pattern.weights(hints, image))
            a = winning_taps(hints, weights, patch_size, native=True)
            b = winning_taps(hints, weights, patch_size, native=False)
            assert a[0].dtype == a[1].dtype == np.int64
            assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
            # float64 weights take the other loop
            a64 = winning_taps(hints, weights.astype(np.float64), patch_size, native=True)
            assert np.array_equal(a64[0], b[0]) and np.array_equal(a64[1], b[1])


@pytest.mark.parametrize("n", [5, 500])  # few painted pixels (planes blanked first) or many (row by row)
def test_render_writes_every_pixel_of_the_planes(n):
    """The planes come uninitialised (np.empty): whatever they held, the pair is numpy's."""
    hints, image = _scene(3, n, shuffle=False)
    pattern = AdaptivePattern()
    whint, wk = winning_taps(hints, np.asarray(pattern.weights(hints, image)), 5, native=True)
    taps = painted_taps(hints, pattern, image, np.random.default_rng(0), whint, wk)
    pad_left, hp, wp = pair_padding(taps, hints.shape, 8, pad=True, splat=True)
    rows = (int(hints.y.min()) - 2, min(int(hints.y.max()) + 2, hints.shape[0] - 1))
    expected = VirtualPatternProjector(backend="numpy", fill=12.0).render(taps, len(hints), pad_left, (hp, wp),
                                                                          hints.shape, rows)
    for garbage, threads in ((np.nan, 1), (7.0, 1), (np.nan, 2), (7.0, 3)):  # (each band writes all its rows)
        planes = [np.full((hp, wp, 3), garbage, np.float32), np.full((hp, wp, 3), garbage, np.float32),
                  np.full((hp, wp), garbage, np.float32), np.full((hp, wp), 3, np.uint8), np.full((hp, wp), 3, np.uint8)]
        pj._kernels.render(taps.y, taps.x, taps.disparity, taps.values, 3, pad_left, wp, hp, 1, 1, 1, 1.0, 12.0,
                           *planes, threads)
        for name, plane in zip(PLANES, planes):
            assert np.array_equal(plane.view(bool) if plane.dtype == np.uint8 else plane, getattr(expected, name)), \
                (name, threads)


def test_kernels_refuse_what_they_cannot_handle():
    k = pj._kernels
    y = np.array([1, 2], np.int32)
    x = np.array([3, 4], np.int32)
    weights = np.ones((9, 2), np.float32)
    for bad_d in ([1.0, 0.0], [1.0, -2.0], [np.inf, 1.0], [np.nan, 1.0]):
        with pytest.raises(ValueError, match="disparities must be finite and > 0"):
            k.winners(y, x, np.array(bad_d), weights, 4, 0, 3, 10, 10)
    with pytest.raises(ValueError, match="below 2048"):
        k.winners(y, x, np.array([1.0, 2.0]), np.full((9, 2), 4096.0, np.float32), 4, 0, 3, 10, 10)
    with pytest.raises(ValueError, match="expected"):  # weights of the wrong size
        k.winners(y, x, np.array([1.0, 2.0]), np.ones((9, 3), np.float32), 4, 0, 3, 10, 10)
    # the grid is clean after a refused call: the next call gives numpy's winners
    hints = Hints(y=y, x=x, disparity=np.array([1.0, 2.0]), shape=(10, 10))
    w = np.asarray(RandomPattern(patch_size=3).weights(hints, None))
    a, b = winning_taps(hints, w, 3, native=True), winning_taps(hints, w, 3, native=False)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])

    def planes(hp, wp):
        return [np.empty((hp, wp, 1), np.float32), np.empty((hp, wp, 1), np.float32), np.empty((hp, wp), np.float32),
                np.empty((hp, wp), np.uint8), np.empty((hp, wp), np.uint8)]

    v = np.zeros((2, 1), np.float32)
    with pytest.raises(ValueError, match="row falls outside"):
        k.render(np.array([0, 5], np.int32), x, np.array([1.0, 1.0]), v, 1, 0, 10, 5, 1, 1, 1, 1.0, 0.0, *planes(5, 10), 1)
    for threads in (1, 2, 5):  # (found by whichever band's thread renders that row)
        with pytest.raises(ValueError, match="falls outside the padded view"):  # lands left of column 0 with padding on
            k.render(y, x, np.array([1.0, 9.5]), v, 1, 0, 10, 5, 1, 1, 1, 1.0, 0.0, *planes(5, 10), threads)
    with pytest.raises(ValueError, match="expected"):  # a plane of the wrong size
        k.render(y, x, np.array([1.0, 1.0]), v, 1, 0, 10, 5, 1, 1, 1, 1.0, 0.0, *planes(5, 9), 1)
    with pytest.raises(ValueError, match="threads must be >= 1"):
        k.render(y, x, np.array([1.0, 1.0]), v, 1, 0, 10, 5, 1, 1, 1, 1.0, 0.0, *planes(5, 10), 0)
    # and a valid call afterwards still matches numpy (the per-column scratch was left clean)
    hints, image = _scene(1, 200, shuffle=False)
    a = VirtualPatternProjector(backend="native").project(hints, AdaptivePattern(), image, np.random.default_rng(0))
    b = VirtualPatternProjector(backend="numpy").project(hints, AdaptivePattern(), image, np.random.default_rng(0))
    for name in PLANES:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("shuffle", [False, True])  # cursor per run / counting sort
@pytest.mark.parametrize("fill", [0.0, 40.0])
def test_render_threads_change_nothing(shuffle, fill, monkeypatch):
    """The compiled loops on 1, 2, 3 or 8 threads: the very pair of numpy's backend, dense and sparse."""
    monkeypatch.setattr(pj, "MIN_ROWS_WORK", 1)  # (threads even for the small pair, and for the
    monkeypatch.setattr(threads_module, "MIN_WORK", 1)  # patterns' and the taps' loops)
    for n, pattern in ((300, AdaptivePattern()), (9000, AdaptivePattern()), (9000, RandomPattern())):
        hints, image = _scene(n, n, shuffle=shuffle, h=180, w=400)  # planes blanked first / row by row
        expected = VirtualPatternProjector(backend="numpy", fill=fill, threads=1).project(
            hints, pattern, image, np.random.default_rng(1))
        for threads in (1, 2, 3, 8):
            pair = VirtualPatternProjector(backend="native", fill=fill, threads=threads).project(
                hints, pattern, image, np.random.default_rng(1))
            for name in PLANES:
                assert np.array_equal(getattr(pair, name), getattr(expected, name)), (name, n, pattern, threads)


def test_threads_follow_the_work_and_the_limit(monkeypatch):
    assert pj.render_threads(0, 100, 8) == 1  # a small pair: one thread
    assert pj.render_threads(0, 10 * pj.MIN_ROWS_WORK, 4) == 4
    assert pj.render_threads(pj.MIN_ROWS_WORK // 16, pj.MIN_ROWS_WORK, 8) == 2  # painted pixels count 16 each
    assert threads_module.worker_threads(5 * 7, 7, 3) == 3 and threads_module.worker_threads(5 * 7, 7, 8) == 5
    with threads_module.thread_cap(2):  # a cap for the block (what project sets for the patterns)
        assert threads_module.worker_threads(10**9) == 2
        with threads_module.thread_cap(1):
            assert threads_module.worker_threads(10**9) == 1
        assert threads_module.worker_threads(10**9) == 2
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert pj.render_threads(0, 10 * pj.MIN_ROWS_WORK) == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "not a number")  # ignored: the CPUs of the process
    from vpp4dc.validation import process_cpus, thread_limit
    assert thread_limit() == process_cpus() >= 1
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(InputError, match="threads: must be an integer >= 1 or None"):
            VirtualPatternProjector(threads=bad)


@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="needs os.fork (POSIX)")
def test_render_helpers_after_fork(monkeypatch):
    """A forked child renders on helper threads of its own (the parent's are not in the child)."""
    import os

    monkeypatch.setattr(pj, "MIN_ROWS_WORK", 1)
    hints, image = _scene(4, 3000, shuffle=False, h=120, w=300)
    expected = VirtualPatternProjector(backend="numpy", threads=1).project(
        hints, AdaptivePattern(), image, np.random.default_rng(2))
    VirtualPatternProjector(backend="native", threads=2).project(  # the parent's helpers start
        hints, AdaptivePattern(), image, np.random.default_rng(2))
    pid = os.fork()
    if pid == 0:  # the child: the same pair on two threads (exit 0), or exit 1
        code = 1
        try:
            pair = VirtualPatternProjector(backend="native", threads=2).project(
                hints, AdaptivePattern(), image, np.random.default_rng(2))
            code = 0 if all(np.array_equal(getattr(pair, n), getattr(expected, n)) for n in PLANES) else 1
        finally:
            os._exit(code)
    import time

    deadline = time.monotonic() + 120  # (a deadlock in the child fails the test instead of hanging it)
    while (done := os.waitpid(pid, os.WNOHANG))[0] == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    if done[0] == 0:
        os.kill(pid, 9)
        os.waitpid(pid, 0)
        pytest.fail("the forked child did not finish its projection within 120 s")
    assert os.WIFEXITED(done[1]) and os.WEXITSTATUS(done[1]) == 0
