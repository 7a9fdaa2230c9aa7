"""Tests of the core's OpenCV matchers (``sgm``, ``bm``) and of their registration through the
core distribution's own entry point.

Synthetic pairs: a smooth random texture; ``right(x) = left(x + d)`` so that a point at column
``x`` in ``left`` is at ``x - d`` in ``right`` (the vpp4dc convention). Sub-pixel shifts are made
with ``cv2.remap`` (bilinear). Sizes are odd (101 x 137) on purpose.
"""

from __future__ import annotations

import importlib.metadata
import pickle

import cv2
import numpy as np
import pluggy
import pytest
from fake_dists import make_dist

import vpp4dc.matching.hookspecs
from vpp4dc.errors import InputError, PluginError
from vpp4dc.matching import default_plugins
from vpp4dc.matching import registry as plugins
from vpp4dc.matching.matcher import MatcherInfo, StereoMatcher, check_disparity_output
from vpp4dc.matching.opencv_matchers import BMMatcher, SGMMatcher

H, W = 101, 137
MARGIN = 32  # texture columns kept on each side so both views are filled everywhere


def textured_pair(
    d: float, channels: int = 3, h: int = H, w: int = W, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Float32 ``(h, w, channels)`` 0..255 views with a constant disparity ``d`` pixels."""
    rng = np.random.default_rng(seed)
    wide = w + 2 * MARGIN
    base = rng.uniform(0, 255, (h // 2 + 2, wide // 2 + 2, channels)).astype(np.float32)
    tex = cv2.resize(base, (wide + 4, h + 4), interpolation=cv2.INTER_LINEAR)
    tex = np.ascontiguousarray(tex.reshape(h + 4, wide + 4, channels)[2:-2, 2:-2])
    map_x = np.tile(np.arange(w, dtype=np.float32) + MARGIN, (h, 1))
    map_y = np.tile(np.arange(h, dtype=np.float32)[:, None], (1, w))
    left = cv2.remap(tex, map_x, map_y, cv2.INTER_LINEAR).reshape(h, w, channels)
    right = cv2.remap(tex, map_x + np.float32(d), map_y, cv2.INTER_LINEAR).reshape(h, w, channels)
    return np.clip(left, 0, 255).astype(np.float32), np.clip(right, 0, 255).astype(np.float32)


def virtual_pair(seed: int = 0, h: int = 120, w: int = 200, density: float = 0.05):
    """A virtual-pattern pair: random-coloured 5x5 patches on black over a planar disparity."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    disp = 0.06 * (xx - w / 2) - 0.04 * (yy - h / 2) + 30.0
    idx = rng.choice(h * w, int(density * h * w), replace=False)
    ys, xs = np.divmod(idx, w)
    left = np.zeros((h, w, 3), np.float32)
    right = np.zeros((h, w, 3), np.float32)
    for y, x in zip(ys, xs):
        colour = rng.uniform(0, 255, 3)
        xr = x - int(round(disp[y, x]))
        left[max(0, y - 2) : y + 3, max(0, x - 2) : x + 3] = colour
        if xr + 2 >= 0:
            right[max(0, y - 2) : y + 3, max(0, xr - 2) : xr + 3] = colour
    return left, right, disp.astype(np.float32)


def interior(a: np.ndarray, d: float) -> np.ndarray:
    """Pixels away from the borders and from the columns with no counterpart (``x < d``)."""
    return a[10:-10, int(np.ceil(d)) + 10 : -10]


MATCHERS = {
    "sgm": SGMMatcher,
    "bm": BMMatcher,
}
# Median absolute error bounds in pixels. SGBM's parabola fit is biased towards integer
# disparities ("pixel locking"), hence a looser bound on the half-pixel shift for sgm.
TOLERANCE = {("sgm", 12.0): 0.1, ("sgm", 7.5): 0.35, ("bm", 12.0): 0.15, ("bm", 7.5): 0.25}


# --------------------------------------------------------------------------- accuracy


@pytest.mark.parametrize("name", sorted(MATCHERS))
@pytest.mark.parametrize("channels", [1, 3])
@pytest.mark.parametrize("d", [12.0, 7.5])
def test_recovers_constant_disparity(name: str, channels: int, d: float) -> None:
    left, right = textured_pair(d, channels)
    out = MATCHERS[name]().compute(left, right)
    inner = interior(out, d)
    valid = np.isfinite(inner)
    assert valid.mean() > 0.9, f"only {valid.mean():.1%} valid in the interior"
    err = np.abs(inner[valid] - d)
    assert np.median(err) < TOLERANCE[(name, d)], f"median abs error {np.median(err):.3f} px"
    assert np.mean(err < 1.0) > 0.95


@pytest.mark.parametrize("name", sorted(MATCHERS))
def test_output_contract(name: str) -> None:
    left, right = textured_pair(12.0)
    out = MATCHERS[name]().compute(left, right)
    assert out.dtype == np.float32 and out.shape == (H, W)
    assert not np.isinf(out).any()
    assert (out[np.isfinite(out)] > 0).all()
    assert check_disparity_output(out, (H, W), name) is out


@pytest.mark.parametrize("name", sorted(MATCHERS))
def test_inputs_not_modified(name: str) -> None:
    left, right = textured_pair(7.5)
    left[0, 0] = 254.6  # a value that rounding would change
    l0, r0 = left.copy(), right.copy()
    MATCHERS[name]().compute(left, right, context=left)
    np.testing.assert_array_equal(left, l0)
    np.testing.assert_array_equal(right, r0)


@pytest.mark.parametrize("name", sorted(MATCHERS))
def test_grey_layouts_agree(name: str) -> None:
    """(H, W, 1), (H, W) and a non-contiguous view give the same result."""
    left, right = textured_pair(12.0, channels=1)
    m = MATCHERS[name]()
    ref = m.compute(left, right)
    np.testing.assert_array_equal(m.compute(left[:, :, 0], right[:, :, 0]), ref)
    wide_l = np.repeat(left, 2, axis=2)[:, :, :1]
    wide_r = np.repeat(right, 2, axis=2)[:, :, :1]
    assert not wide_l.flags.c_contiguous
    np.testing.assert_array_equal(m.compute(wide_l, wide_r), ref)


def test_bm_converts_colour_to_grey() -> None:
    left, right = textured_pair(12.0, channels=3)
    grey_l = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)[:, :, None]
    grey_r = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)[:, :, None]
    m = BMMatcher()
    np.testing.assert_array_equal(m.compute(left, right), m.compute(grey_l, grey_r))


@pytest.mark.parametrize("name", sorted(MATCHERS))
@pytest.mark.parametrize("shape", [(1, 1), (3, 2), (9, 5), (31, 17)])
def test_tiny_and_odd_sizes(name: str, shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(1)
    left = rng.uniform(0, 255, shape + (3,)).astype(np.float32)
    right = rng.uniform(0, 255, shape + (3,)).astype(np.float32)
    out = MATCHERS[name]().compute(left, right)
    assert out.shape == shape and out.dtype == np.float32
    check_disparity_output(out, shape, name)


def test_sgm_on_virtual_pattern_pair() -> None:
    """The SGM defaults recover a plane from sparse patches on black (the VPP use case)."""
    left, right, disp = virtual_pair()
    out = SGMMatcher().compute(left, right)
    band = int(disp.max()) + 3  # left columns whose patches fall outside the right view
    inner, gt = out[5:-5, band:-5], disp[5:-5, band:-5]
    valid = np.isfinite(inner)
    assert valid.mean() > 0.95
    err = np.abs(inner[valid] - gt[valid])
    # Patches are drawn at round(d), so ~0.25 px of the error is the pair's own quantisation.
    assert err.mean() < 0.4, f"mean abs error {err.mean():.3f} px"
    assert np.mean(err > 1.0) < 0.01


# --------------------------------------------------------------------------- padding


@pytest.mark.parametrize("name", sorted(MATCHERS))
def test_leftmost_columns_get_estimates(name: str) -> None:
    """Without padding OpenCV leaves the columns x < num_disparities without estimate."""
    d = 12.0
    left, right = textured_pair(d, channels=1)
    m = MATCHERS[name](num_disparities=48)
    cols = slice(int(d) + 10, 48)

    lu = np.rint(left[:, :, 0]).astype(np.uint8)
    ru = np.rint(right[:, :, 0]).astype(np.uint8)
    if name == "sgm":
        raw = cv2.StereoSGBM_create(0, 48, 3).compute(lu, ru)
    else:
        raw = cv2.StereoBM_create(48, 9).compute(lu, ru)
    assert (raw[10:-10, cols] < 0).all()  # OpenCV's invalid marker everywhere there
    assert (raw[10:-10, 60:-10] > 0).mean() > 0.9  # ... but not further right

    out = m.compute(left, right)
    strip = out[10:-10, cols]
    assert np.isfinite(strip).mean() > 0.9
    assert np.nanmedian(np.abs(strip - d)) < 0.15


def test_bm_top_and_bottom_rows_get_estimates() -> None:
    d = 12.0
    left, right = textured_pair(d, channels=1)
    out = BMMatcher(block_size=15).compute(left, right)
    rows = np.r_[0:7, H - 7 : H]
    strip = out[rows, int(d) + 10 : -10]
    assert np.isfinite(strip).mean() > 0.8
    assert np.nanmedian(np.abs(strip - d)) < 0.25


# --------------------------------------------------------------------------- invalid -> NaN


def test_textureless_pair_is_all_nan_for_bm() -> None:
    black = np.zeros((40, 50, 1), np.float32)
    out = BMMatcher().compute(black, black)
    assert out.dtype == np.float32 and np.isnan(out).all()


def test_values_below_min_disparity_become_nan() -> None:
    left, right = textured_pair(12.0, channels=1)
    for m in (SGMMatcher(min_disparity=16, num_disparities=32),
              BMMatcher(min_disparity=16, num_disparities=32)):
        out = m.compute(left, right)
        assert (out[np.isfinite(out)] >= 16).all()
        assert np.isnan(out).any()


@pytest.mark.parametrize("name", sorted(MATCHERS))
def test_fixed_point_conversion_matches_opencv(name: str) -> None:
    """Output = OpenCV's int16 / 16 on the padded views; OpenCV's invalid values -> NaN."""
    left, right = textured_pair(7.5, channels=1)
    lu = np.rint(left[:, :, 0]).astype(np.uint8)
    ru = np.rint(right[:, :, 0]).astype(np.uint8)
    if name == "sgm":
        m = SGMMatcher(num_disparities=32, block_size=5, mode="sgbm")
        cvm = cv2.StereoSGBM_create(
            minDisparity=0, numDisparities=32, blockSize=5, P1=50, P2=800, disp12MaxDiff=1,
            preFilterCap=15, uniquenessRatio=15, speckleWindowSize=50, speckleRange=2,
            mode=cv2.STEREO_SGBM_MODE_SGBM,
        )
        border = (0, 0, 32, 5)
    else:
        m = BMMatcher(num_disparities=32)
        cvm = cv2.StereoBM_create(32, 9)
        cvm.setTextureThreshold(10)
        cvm.setUniquenessRatio(5)
        cvm.setPreFilterCap(31)
        cvm.setDisp12MaxDiff(1)
        border = (4, 5, 32, 9)
    pad = [cv2.copyMakeBorder(v, *border, cv2.BORDER_REPLICATE) for v in (lu, ru)]
    raw = cvm.compute(*pad)[border[0] : border[0] + H, border[2] : border[2] + W]
    assert (raw <= 0).any() and (raw > 0).any()
    expected = np.where(raw > 0, raw.astype(np.float32) / 16, np.nan).astype(np.float32)
    np.testing.assert_array_equal(m.compute(left, right), expected)


# --------------------------------------------------------------------------- options


def test_sgm_info_and_penalties() -> None:
    m = SGMMatcher(num_disparities=64, min_disparity=4, block_size=5)
    assert m.info == MatcherInfo(
        name="sgm",
        description=m.info.description,
        max_disparity=67.0,
        divisor=1,
        uses_context=False,
        needs_gpu=False,
        adapts_range=True,  # adapt_range=True by default: the search follows the frame's hints
    )
    assert m.penalties(1) == (2 * 25, 32 * 25)
    assert m.penalties(3) == (2 * 3 * 25, 32 * 3 * 25)
    assert SGMMatcher(p1=10, p2=100).penalties(3) == (10, 100)
    assert isinstance(m, StereoMatcher)


def test_bm_info() -> None:
    m = BMMatcher(num_disparities=128)
    assert m.info.name == "bm" and m.info.max_disparity == 127.0
    assert m.info.divisor == 1 and not m.info.uses_context and not m.info.needs_gpu
    assert isinstance(m, StereoMatcher)


def test_defaults() -> None:
    o = SGMMatcher().options
    assert o["num_disparities"] == 192 and o["block_size"] == 5 and o["mode"] == "hh"
    assert o["p1"] is None and o["p2"] is None and o["min_disparity"] == 0
    assert o["uniqueness_ratio"] == 15 and o["disp12_max_diff"] == 1
    # Tuned on real frames (docs/tuning.md): a weak P1 = 2*C*bs^2, the usual P2 = 32*C*bs^2.
    assert SGMMatcher().penalties(3) == (2 * 3 * 25, 32 * 3 * 25)
    assert SGMMatcher(block_size=3).penalties(1) == (18, 288)
    assert BMMatcher().options["num_disparities"] == 192


@pytest.mark.parametrize(
    "kwargs, option",
    [
        ({"num_disparities": 0}, "num_disparities"),
        ({"num_disparities": 100}, "num_disparities"),
        ({"num_disparities": 64.0}, "num_disparities"),
        ({"block_size": 4}, "block_size"),
        ({"block_size": 33}, "block_size"),
        ({"block_size": True}, "block_size"),
        ({"mode": "fast"}, "mode"),
        ({"p1": -1}, "p1"),
        ({"p1": 100, "p2": 50}, "p2"),
        ({"uniqueness_ratio": 101}, "uniqueness_ratio"),
        ({"speckle_window_size": -1}, "speckle_window_size"),
        ({"speckle_range": -2}, "speckle_range"),
        ({"disp12_max_diff": "1"}, "disp12_max_diff"),
        ({"pre_filter_cap": 0}, "pre_filter_cap"),
        ({"min_disparity": -4}, "min_disparity"),
    ],
)
def test_sgm_option_errors(kwargs: dict, option: str) -> None:
    with pytest.raises(ValueError, match=rf"^{option}: "):
        SGMMatcher(**kwargs)


def test_sgm_p2_must_exceed_default_p1() -> None:
    m = SGMMatcher(p2=10)  # p1 defaults to 2*C*25 >= 50
    left, right = textured_pair(12.0)
    with pytest.raises(ValueError, match=r"^p2: "):
        m.compute(left, right)


def test_sgm_opencv_clamps_disp12_and_pre_filter_cap() -> None:
    """Documented OpenCV behaviour: disp12_max_diff <= 0 acts as 1, pre_filter_cap < 15 as 15."""
    left, right, _ = virtual_pair()
    base = SGMMatcher(num_disparities=64).compute(left, right)
    for kw in ({"disp12_max_diff": -1}, {"disp12_max_diff": 0}, {"pre_filter_cap": 1}):
        np.testing.assert_array_equal(SGMMatcher(num_disparities=64, **kw).compute(left, right), base)
    assert not np.array_equal(
        SGMMatcher(num_disparities=64, pre_filter_cap=31).compute(left, right), base, equal_nan=True
    )


def test_options_are_keyword_only() -> None:
    with pytest.raises(TypeError):
        SGMMatcher(64)  # type: ignore[misc]
    with pytest.raises(TypeError):
        BMMatcher(64)  # type: ignore[misc]


@pytest.mark.parametrize(
    "kwargs, option",
    [
        ({"num_disparities": 8}, "num_disparities"),
        ({"block_size": 3}, "block_size"),
        ({"block_size": 10}, "block_size"),
        ({"texture_threshold": -1}, "texture_threshold"),
        ({"uniqueness_ratio": -1}, "uniqueness_ratio"),
        ({"pre_filter_type": "median"}, "pre_filter_type"),
        ({"pre_filter_size": 4}, "pre_filter_size"),
        ({"pre_filter_cap": 64}, "pre_filter_cap"),
        ({"speckle_window_size": 1.5}, "speckle_window_size"),
        ({"min_disparity": -1}, "min_disparity"),
    ],
)
def test_bm_option_errors(kwargs: dict, option: str) -> None:
    with pytest.raises(ValueError, match=rf"^{option}: "):
        BMMatcher(**kwargs)


@pytest.mark.parametrize("name", sorted(MATCHERS))
def test_input_errors(name: str) -> None:
    m = MATCHERS[name]()
    a = np.zeros((20, 30, 3), np.float32)
    with pytest.raises(InputError, match="must match"):
        m.compute(a, np.zeros((20, 31, 3), np.float32))
    with pytest.raises(InputError, match="must match"):
        m.compute(a, np.zeros((20, 30, 1), np.float32))
    with pytest.raises(InputError, match="left"):
        m.compute(np.zeros((20, 30, 2), np.float32), a)
    bad = a.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(InputError, match="right: contains NaN"):
        m.compute(a, bad)


def test_numpy_integer_options_accepted() -> None:
    m = SGMMatcher(num_disparities=np.int64(32), block_size=np.int32(5))
    assert m.options["num_disparities"] == 32 and type(m.options["num_disparities"]) is int


# --------------------------------------------------------------------------- pickling, repr


@pytest.mark.parametrize(
    "matcher",
    [SGMMatcher(num_disparities=32, mode="3way", p1=20, p2=200), BMMatcher(block_size=7)],
    ids=["sgm", "bm"],
)
def test_pickle_round_trip(matcher) -> None:
    clone = pickle.loads(pickle.dumps(matcher))
    assert type(clone) is type(matcher)
    assert clone == matcher and hash(clone) == hash(matcher)
    assert clone.options == matcher.options and repr(clone) == repr(matcher)
    left, right = textured_pair(7.5)
    np.testing.assert_array_equal(clone.compute(left, right), matcher.compute(left, right))


def test_repr_shows_options() -> None:
    r = repr(SGMMatcher(num_disparities=64, mode="sgbm", block_size=5))
    assert r.startswith("SGMMatcher(") and "num_disparities=64" in r
    assert "mode='sgbm'" in r and "block_size=5" in r and "p1=None" in r
    r = repr(BMMatcher(texture_threshold=3))
    assert r.startswith("BMMatcher(") and "texture_threshold=3" in r


def test_modes_all_run() -> None:
    left, right = textured_pair(12.0, channels=1)
    for mode in ("sgbm", "hh", "3way", "hh4"):
        out = SGMMatcher(mode=mode, num_disparities=32).compute(left, right)
        assert np.nanmedian(np.abs(interior(out, 12.0) - 12.0)) < 0.1, mode


# --------------------------------------------------------------------------- plugin


def test_register_matchers_hook() -> None:
    calls: dict[str, tuple] = {}

    def register(name, factory, *, description=None):
        calls[name] = (factory, description)

    default_plugins.register_matchers(register)
    assert set(calls) == {"sgm", "bm"}
    assert calls["sgm"][0] is SGMMatcher and calls["bm"][0] is BMMatcher
    assert all(isinstance(desc, str) and desc for _, desc in calls.values())
    for name, (factory, _) in calls.items():
        matcher = factory(num_disparities=16)
        assert isinstance(matcher, StereoMatcher)
        assert matcher.info.name == name  # the registered name and the declared one agree


def test_core_entry_point_is_installed() -> None:
    eps = importlib.metadata.entry_points(group="vpp4dc")
    ours = [ep for ep in eps if ep.value == plugins.CORE_MODULE]
    assert len(ours) == 1, f"entry points in group 'vpp4dc': {[(ep.name, ep.value) for ep in eps]}"
    ep = ours[0]
    assert ep.name == plugins.CORE_PLUGIN == "core"
    assert ep.dist is not None and ep.dist.name == "vpp4dc"
    assert ep.load() is default_plugins


def test_pluggy_discovers_the_core_plugin() -> None:
    pm = pluggy.PluginManager("vpp4dc")
    pm.add_hookspecs(vpp4dc.matching.hookspecs)
    pm.load_setuptools_entrypoints("vpp4dc", name="core")
    names: list[str] = []
    pm.hook.register_matchers(register=lambda name, factory, **kw: names.append(name))
    assert sorted(names) == ["bm", "sgm"]


def test_registry_lists_the_opencv_matchers_as_the_core_s() -> None:
    plugins.reset()
    try:
        by_name = {r.name: r for r in plugins.list_matchers()}
        for name in ("sgm", "bm"):
            assert (by_name[name].distribution, by_name[name].plugin) == ("vpp4dc", "core")
        assert plugins.report()["plugins"][0] == {"plugin": "core", "distribution": "vpp4dc", "version": vpp4dc.__version__}
    finally:
        plugins.reset()


def test_without_the_core_entry_point_the_core_registers_itself(monkeypatch) -> None:
    """A source checkout without installed metadata keeps sgm/bm, with a warning saying why."""
    real = importlib.metadata.entry_points

    def without_core(**kw):
        return [ep for ep in real(**kw) if ep.value != plugins.CORE_MODULE]

    monkeypatch.setattr(plugins.metadata, "entry_points", without_core)
    plugins.reset()
    try:
        with pytest.warns(RuntimeWarning, match=r"core's entry point .*not installed.*registered directly"):
            by_name = {r.name: r for r in plugins.list_matchers()}
        assert by_name["sgm"].distribution == by_name["bm"].distribution == "vpp4dc"
        assert {"random", "rgb", "adaptive"} <= {r.name for r in plugins.list_patterns()}
        core = plugins.report()["plugins"][0]
        assert core["plugin"] == "core" and core["distribution"] == "vpp4dc" and "registered directly" in core["note"]
        assert isinstance(plugins.create_matcher("sgm", num_disparities=16), SGMMatcher)
    finally:
        plugins.reset()


STALE_OPENCV_PLUGIN = """
import vpp4dc


@vpp4dc.hookimpl
def register_matchers(register):
    register("sgm", object)
    register("bm", object)
"""


def test_a_leftover_vpp4dc_opencv_is_named_as_the_one_to_uninstall(site) -> None:
    make_dist(site, "vpp4dc-opencv", "vpp4dc_opencv", STALE_OPENCV_PLUGIN, ep_name="opencv", version="0.1.0")
    both = (r"'sgm' is registered by two distributions: .*'vpp4dc' \(plugin 'core'\)"
            r".*the core has its own 'sgm': uninstall 'vpp4dc-opencv'")
    with pytest.warns(RuntimeWarning, match=both):  # issue 16: only the clashing names are refused
        plugins.list_matchers()
    with pytest.raises(PluginError, match=both + "$"):
        plugins.create_matcher("sgm")
