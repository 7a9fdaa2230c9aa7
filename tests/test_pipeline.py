from __future__ import annotations

import warnings

import attrs
import numpy as np
import pytest

from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.errors import InputError, PluginError
from vpp4dc.matching.matcher import MatcherInfo
from vpp4dc.projection.pattern import AdaptivePattern, RandomPattern, RGBPattern
from vpp4dc.completion.pipeline import Pipeline
from vpp4dc.matching.registry import create_matcher
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.datasets.hint_sampling import sample_random_hints
from vpp4dc.completion.baselines import nearest_interpolation

FOCAL = 200.0
BASELINE = 0.2


class RecordingMatcher:
    """Returns a fixed disparity and records what it was given."""

    def __init__(self, value: float = 8.0, uses_context: bool = False, divisor: int = 1, out=None):
        self.value = value
        self.info = MatcherInfo(name="recording", max_disparity=100, divisor=divisor, uses_context=uses_context)
        self.calls: list[dict] = []
        self.out = out

    def compute(self, left, right, *, context=None, hints=None):
        self.calls.append({"left": left, "right": right, "context": context})
        if self.out is not None:
            return self.out(left)
        return np.full(left.shape[:2], self.value, dtype=np.float32)


def rig(w: int, h: int, **kw) -> VirtualRig:
    return VirtualRig(Intrinsics(FOCAL, FOCAL, w / 2, h / 2), baseline=BASELINE, **kw)


@pytest.fixture
def sgm():
    return create_matcher("sgm", num_disparities=64)


def test_sgm_completes_a_slanted_plane(plane_scene, sgm):
    image, depth = plane_scene["image"], plane_scene["depth"]
    sparse, _ = sample_random_hints(depth, density=0.05, seed=1)
    pipe = Pipeline(rig=rig(160, 96), matcher=sgm)
    out = pipe.complete(image, sparse)
    assert out.depth.shape == depth.shape and out.depth.dtype == np.float32
    assert np.isfinite(out.depth).all()
    # against the nearest interpolation of the same hints, on the pixels that are not hints:
    # at 5 % hints VPP + SGM is 1.80-1.83x its mean relative error on this random-texture plane
    # (a plane is interpolation's best case); a regression of ~10 % fails
    off = sparse == 0
    vpp = float(np.mean(np.abs(out.depth - depth)[off] / depth[off]))
    nearest = float(np.mean(np.abs(nearest_interpolation(sparse) - depth)[off] / depth[off]))
    assert vpp < 2.0 * nearest, (vpp, nearest)
    assert out.valid.mean() > 0.8
    assert set(out.timings) == {"hints", "project", "match", "total"}
    assert len(out.hints) == int((sparse > 0).sum())


def test_sgm_beats_nearest_interpolation_where_hints_are_sparse(plane_scene, sgm):
    """At 0.5 % hints VPP + SGM has a lower error than the nearest interpolation of the same hints
    (measured over seeds 1-3: mean relative error 0.0154 against 0.0213, ratio 0.72)."""
    image, depth = plane_scene["image"], plane_scene["depth"]
    pipe = Pipeline(rig=rig(160, 96), matcher=sgm)
    vpp, nearest = [], []
    for seed in (1, 2, 3):
        sparse, _ = sample_random_hints(depth, density=0.005, seed=seed)
        off = sparse == 0
        vpp.append(np.mean(np.abs(pipe.complete(image, sparse).depth - depth)[off] / depth[off]))
        nearest.append(np.mean(np.abs(nearest_interpolation(sparse) - depth)[off] / depth[off]))
    assert np.mean(vpp) < 0.85 * np.mean(nearest), (vpp, nearest)


@pytest.mark.parametrize("pattern", [RandomPattern(), RGBPattern(), AdaptivePattern(), RandomPattern(colour=False)])
def test_every_pattern_runs_end_to_end(plane_scene, sgm, pattern):
    sparse, _ = sample_random_hints(plane_scene["depth"], density=0.05, seed=2)
    out = Pipeline(rig=rig(160, 96), matcher=sgm, pattern=pattern).complete(plane_scene["image"], sparse)
    rel = np.abs(out.depth - plane_scene["depth"]) / plane_scene["depth"]
    assert np.median(rel) < 0.05


def test_disparity_to_depth_uses_the_rig(plane_scene):
    m = RecordingMatcher(value=8.0)
    sparse, _ = sample_random_hints(plane_scene["depth"], count=50, seed=0)
    out = Pipeline(rig=rig(160, 96), matcher=m).complete(plane_scene["image"], sparse)
    np.testing.assert_allclose(out.disparity, 8.0)
    np.testing.assert_allclose(out.depth, FOCAL * BASELINE / 8.0, rtol=1e-6)


def test_inputs_are_not_modified_and_results_are_deterministic(plane_scene, sgm):
    image = plane_scene["image"].copy()
    sparse, _ = sample_random_hints(plane_scene["depth"], density=0.05, seed=3)
    sparse_copy = sparse.copy()
    image.setflags(write=False)
    sparse.setflags(write=False)
    pipe = Pipeline(rig=rig(160, 96), matcher=sgm, seed=5)
    a = pipe.complete(image, sparse)
    b = pipe.complete(image, sparse)
    assert np.array_equal(image, plane_scene["image"]) and np.array_equal(sparse, sparse_copy)
    assert np.array_equal(a.depth, b.depth)
    assert np.array_equal(a.pair.left, b.pair.left)
    c = attrs.evolve(pipe, seed=6).complete(image, sparse)
    assert not np.array_equal(a.pair.left, c.pair.left)


def test_no_hints_gives_a_documented_all_invalid_result(plane_scene):
    m = RecordingMatcher()
    with pytest.warns(RuntimeWarning, match="no valid hint"):
        out = Pipeline(rig=rig(160, 96), matcher=m).complete(plane_scene["image"], np.zeros((96, 160), np.float32))
    assert np.isnan(out.depth).all() and not out.valid.any() and out.pair is None
    assert m.calls == []


def test_padding_divisor_and_crop(plane_scene):
    m = RecordingMatcher(divisor=32)
    sparse, _ = sample_random_hints(plane_scene["depth"], density=0.02, seed=4)
    out = Pipeline(rig=rig(160, 96), matcher=m).complete(plane_scene["image"], sparse)
    left = m.calls[0]["left"]
    assert left.shape[0] % 32 == 0 and left.shape[1] % 32 == 0
    assert out.pair.pad_left > 0  # hints near the left edge have disparity up to 16 px
    assert out.depth.shape == (96, 160)


def test_context_is_passed_only_to_matchers_that_use_it(plane_scene):
    sparse, _ = sample_random_hints(plane_scene["depth"], count=100, seed=0)
    plain, ctx = RecordingMatcher(), RecordingMatcher(uses_context=True)
    Pipeline(rig=rig(160, 96), matcher=plain).complete(plane_scene["image"], sparse)
    out = Pipeline(rig=rig(160, 96), matcher=ctx).complete(plane_scene["image"], sparse)
    assert plain.calls[0]["context"] is None
    context = ctx.calls[0]["context"]
    assert context.shape == ctx.calls[0]["left"].shape[:2] + (3,) and context.dtype == np.float32
    # the context is the real image, aligned with the padded left view
    crop = out.pair.crop(context)
    assert np.array_equal(crop, plane_scene["image"].astype(np.float32))


def test_vertical_rig_completes_a_plane(sgm):
    h, w = 160, 96  # the plane varies along y so a vertical rig sees it
    g = np.random.default_rng(3)
    image = g.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = np.broadcast_to(2.5 + 2.5 * np.arange(h, dtype=np.float32)[:, None] / (h - 1), (h, w)).copy()
    sparse, _ = sample_random_hints(depth, density=0.05, seed=1)
    out = Pipeline(rig=rig(w, h, direction="below"), matcher=sgm).complete(image, sparse)
    assert np.median(np.abs(out.depth - depth) / depth) < 0.02


@pytest.mark.parametrize(
    "bad_output,match",
    [
        (lambda left: np.zeros(left.shape[:2], np.float64), "dtype float64"),
        (lambda left: np.zeros((3, 3), np.float32), r"shape \(3, 3\)"),
        (lambda left: -np.ones(left.shape[:2], np.float32), "negative"),
        (lambda left: np.full(left.shape[:2], np.inf, np.float32), "inf"),
        (lambda left: [[1.0]], "list"),
    ],
)
def test_contract_check_names_the_matcher(plane_scene, bad_output, match):
    sparse, _ = sample_random_hints(plane_scene["depth"], count=20, seed=0)
    m = RecordingMatcher(out=bad_output)
    with pytest.raises(PluginError, match=f"matcher 'recording'.*{match}"):
        Pipeline(rig=rig(160, 96), matcher=m).complete(plane_scene["image"], sparse)


def test_warns_about_hints_beyond_the_matchers_range(plane_scene):
    sparse, _ = sample_random_hints(plane_scene["depth"], count=20, seed=0)
    m = RecordingMatcher()
    m.info = attrs.evolve(m.info, max_disparity=4.0)
    with pytest.warns(RuntimeWarning, match="max_disparity 4"):
        Pipeline(rig=rig(160, 96), matcher=m).complete(plane_scene["image"], sparse)


def test_holes_are_filled_from_the_nearest_estimate(plane_scene):
    def half(left):
        out = np.full(left.shape[:2], 10.0, np.float32)
        out[:, : left.shape[1] // 2] = np.nan
        return out

    sparse, _ = sample_random_hints(plane_scene["depth"], count=20, seed=0)
    out = Pipeline(rig=rig(160, 96), matcher=RecordingMatcher(out=half)).complete(plane_scene["image"], sparse)
    assert not out.valid.all() and out.valid.any()
    np.testing.assert_allclose(out.depth, FOCAL * BASELINE / 10.0, rtol=1e-6)
    raw = Pipeline(rig=rig(160, 96), matcher=RecordingMatcher(out=half), fill_holes=False).complete(plane_scene["image"], sparse)
    assert np.isnan(raw.depth[~raw.valid]).all()


def test_image_is_optional_for_random_patterns(plane_scene):
    sparse, _ = sample_random_hints(plane_scene["depth"], count=20, seed=0)
    out = Pipeline(rig=rig(160, 96), matcher=RecordingMatcher()).complete(None, sparse)
    assert out.depth.shape == (96, 160)
    with pytest.raises(InputError, match="needs the RGB image"):
        Pipeline(rig=rig(160, 96), matcher=RecordingMatcher(), pattern=AdaptivePattern()).complete(None, sparse)


@pytest.mark.parametrize(
    "image,depth,match",
    [
        (np.zeros((10, 12, 3), np.uint8), np.zeros((10, 13), np.float32), "image has shape .* but sparse_depth"),
        (np.zeros((10, 12, 3), np.uint8), np.full((10, 12), np.nan, np.float32), "NaN"),
        (np.zeros((10, 12, 3), np.uint8), np.full((10, 12), np.inf, np.float32), "infinite"),
        (np.zeros((10, 12, 3), np.uint8), -np.ones((10, 12), np.float32), "negative"),
        (np.zeros((10, 12, 3), np.uint8), np.ones((10, 12), np.uint16), "integer dtype"),
        (np.zeros((10, 12, 3), np.uint8), np.ones((10, 12, 2), np.float32), "2-D"),
        (np.zeros((10, 12, 5), np.uint8), np.ones((10, 12), np.float32), "image: expected shape"),
        (np.zeros((10, 12, 3), np.int64), np.ones((10, 12), np.float32), "image: dtype int64"),
        (np.full((10, 12, 3), 300.0), np.ones((10, 12), np.float32), "0..255"),
        ("not an image", np.ones((10, 12), np.float32), "image"),
    ],
)
def test_bad_inputs_name_the_argument(image, depth, match):
    with pytest.raises(InputError, match=match):
        Pipeline(rig=rig(12, 10), matcher=RecordingMatcher()).complete(image, depth)


def test_grey_and_rgba_and_16bit_images_are_accepted(plane_scene):
    sparse, _ = sample_random_hints(plane_scene["depth"], count=30, seed=0)
    pipe = Pipeline(rig=rig(160, 96), matcher=RecordingMatcher(), pattern=RGBPattern())
    grey = plane_scene["image"][:, :, 0]
    rgba = np.concatenate([plane_scene["image"], np.full((96, 160, 1), 255, np.uint8)], axis=2)
    img16 = plane_scene["image"].astype(np.uint16) * 257
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for img in (grey, rgba, img16):
            assert pipe.complete(img, sparse).depth.shape == (96, 160)


def test_fusion_fills_the_matchers_holes_from_the_interpolated_hints(plane_scene):
    from vpp4dc.completion.baselines import linear_interpolation
    from vpp4dc.completion.fusion import Fusion

    def half(left):
        out = np.full(left.shape[:2], 10.0, np.float32)
        out[:, : left.shape[1] // 2] = np.nan
        return out

    sparse, _ = sample_random_hints(plane_scene["depth"], count=200, seed=0)
    pipe = Pipeline(rig=rig(160, 96), matcher=RecordingMatcher(out=half), fusion=Fusion())
    out = pipe.complete(plane_scene["image"], sparse)
    lin = linear_interpolation(sparse)
    holes = ~out.valid & (sparse == 0)
    assert holes.any()
    np.testing.assert_allclose(out.depth[holes], lin[holes], rtol=1e-6)
    kept = out.valid & (sparse == 0)
    np.testing.assert_allclose(out.depth[kept], FOCAL * BASELINE / 10.0, rtol=1e-6)
    assert np.array_equal(out.depth[sparse > 0], sparse[sparse > 0])  # hints keep their value


# --------------------------------------------------------------------------- degenerate matcher outputs


@pytest.mark.parametrize("value", [1e-40, 3e38, np.nan, 0.0], ids=["tiny-1e-40", "huge-3e38", "nan", "zero"])
def test_a_matcher_returning_degenerate_disparities_is_an_error_not_an_invalid_map(plane_scene, value):
    # 1e-40 px: b·f / d overflows float32 (would be inf); 3e38 px: a match far outside the target view.
    # Issue 16 item 5: nothing usable left is an error (it used to be an all-NaN map + a warning,
    # which `vpp4dc complete` wrote as an all-zero depth file with exit 0), with or without fusion.
    from vpp4dc.completion.fusion import Fusion

    sparse, _ = sample_random_hints(plane_scene["depth"], count=50, seed=0)
    m = RecordingMatcher(value=value)
    for fusion in (None, Fusion()):
        with pytest.raises(PluginError, match=r"matcher 'recording' gave no usable disparity for this frame: "
                                              r".*nothing valid is left"):
            Pipeline(rig=rig(160, 96), matcher=m, fusion=fusion).complete(plane_scene["image"], sparse)
    assert len(m.calls) == 2


def test_degenerate_pixels_are_holes_filled_from_the_usable_ones(plane_scene):
    def mixed(left):
        out = np.full(left.shape[:2], 10.0, np.float32)
        out[:, ::3] = 1e-40
        out[:, 1::3] = 3e38
        return out

    sparse, _ = sample_random_hints(plane_scene["depth"], count=20, seed=0)
    out = Pipeline(rig=rig(160, 96), matcher=RecordingMatcher(out=mixed)).complete(plane_scene["image"], sparse)
    assert np.array_equal(out.valid, np.isfinite(out.disparity))
    assert 0.2 < out.valid.mean() < 0.5
    np.testing.assert_allclose(out.disparity[out.valid], 10.0)
    np.testing.assert_allclose(out.depth, FOCAL * BASELINE / 10.0, rtol=1e-6)  # every hole filled, none inf


# --------------------------------------------------------------------------- hints= for matchers that use them


class HintReader(RecordingMatcher):
    """Declares uses_hints and records the hint map it gets."""

    def __init__(self) -> None:
        super().__init__()
        self.info = attrs.evolve(self.info, uses_hints=True)


class OldProtocolMatcher:
    """A matcher written before ``hints=`` joined the protocol: still works in the pipeline."""

    info = MatcherInfo(name="old", max_disparity=100)

    def compute(self, left, right, *, context=None):
        return np.full(left.shape[:2], 8.0, dtype=np.float32)


def test_hints_are_passed_to_matchers_that_declare_uses_hints_only(plane_scene):
    from vpp4dc.completion.pipeline import hint_map

    sparse, _ = sample_random_hints(plane_scene["depth"], count=40, seed=1)
    reader = HintReader()

    def record(left, right, *, context=None, hints=None):
        reader.calls.append({"left": left, "hints": hints})
        return np.full(left.shape[:2], 8.0, np.float32)

    reader.compute = record
    out = Pipeline(rig=rig(160, 96), matcher=reader).complete(plane_scene["image"], sparse)
    given = reader.calls[0]["hints"]
    assert given.shape == reader.calls[0]["left"].shape[:2] and given.dtype == np.float32
    np.testing.assert_array_equal(given, hint_map(out.pair, out.hints))
    assert int(np.isfinite(given).sum()) == len(out.hints) == 40
    old = Pipeline(rig=rig(160, 96), matcher=OldProtocolMatcher()).complete(plane_scene["image"], sparse)
    np.testing.assert_allclose(old.disparity, 8.0)


# --------------------------------------------------------------------------- complete_batch


class BatchRecorder:
    """A batch matcher whose disparity depends on the frame (mean of its left view / 20)."""

    def __init__(self, uses_hints: bool = False) -> None:
        # divisor 32 (like the networks): frames of one size get one padded size
        self.info = MatcherInfo(name="batch-recorder", max_disparity=100, uses_hints=uses_hints, divisor=32)
        self.batches: list[int] = []
        self.singles = 0

    def compute(self, left, right, *, context=None, hints=None):
        self.singles += 1
        return np.full(left.shape[:2], 1.0 + float(left.mean()) / 20.0, dtype=np.float32)

    def compute_batch(self, lefts, rights, *, contexts=None, hints=None):
        self.batches.append(len(lefts))
        if self.info.uses_hints:
            assert hints is not None and len(hints) == len(lefts)
        return [np.full(a.shape[:2], 1.0 + float(a.mean()) / 20.0, dtype=np.float32) for a in lefts]


def _frames(plane_scene, n, seed=0):
    out = []
    for i in range(n):
        sparse, _ = sample_random_hints(plane_scene["depth"], count=30, seed=seed + i)
        image = np.roll(plane_scene["image"], 7 * i, axis=1)
        out.append((image, sparse))
    return out


@pytest.mark.parametrize("uses_hints", [False, True])
def test_complete_batch_batches_frames_of_one_size_and_equals_complete(plane_scene, uses_hints):
    from vpp4dc.matching.matcher import BatchStereoMatcher

    frames = _frames(plane_scene, 3)
    m = BatchRecorder(uses_hints=uses_hints)
    assert isinstance(m, BatchStereoMatcher)
    pipe = Pipeline(rig=rig(160, 96), matcher=m)
    assert len({pipe.project(i, s).padded_shape for i, s in frames}) == 1
    batch = pipe.complete_batch([f[0] for f in frames], [f[1] for f in frames])
    assert m.singles == 0 and m.batches == [3]
    single = [pipe.complete(i, s) for i, s in frames]
    assert len(batch) == 3
    for a, b in zip(batch, single):
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.disparity, b.disparity)
        assert a.dropped_hints == b.dropped_hints and set(a.timings) == set(b.timings)
    assert len({float(np.nanmean(c.disparity)) for c in batch}) == 3  # each frame kept its own result


def test_complete_batch_falls_back_to_compute_and_handles_odd_frames(plane_scene, sgm):
    frames = _frames(plane_scene, 2)
    pipe = Pipeline(rig=rig(160, 96), matcher=sgm)
    small_img, small_depth = plane_scene["image"][:64, :96], plane_scene["depth"][:64, :96]
    sparse_small, _ = sample_random_hints(small_depth, count=30, seed=9)
    images = [frames[0][0], None, small_img, frames[1][0]]
    depths = [frames[0][1], np.zeros((96, 160), np.float32), sparse_small, frames[1][1]]
    with pytest.warns(RuntimeWarning, match="no valid hint"):
        batch = pipe.complete_batch(images, depths)
    assert batch[1].pair is None and np.isnan(batch[1].depth).all()
    assert batch[2].depth.shape == (64, 96)  # a frame of another size: its own group
    np.testing.assert_array_equal(batch[2].depth, pipe.complete(small_img, sparse_small).depth)
    np.testing.assert_array_equal(batch[0].depth, pipe.complete(*frames[0]).depth)
    np.testing.assert_array_equal(batch[3].depth, pipe.complete(*frames[1]).depth)


def test_complete_batch_errors(plane_scene):
    frames = _frames(plane_scene, 2)

    class Short(BatchRecorder):
        def compute_batch(self, lefts, rights, *, contexts=None, hints=None):
            return super().compute_batch(lefts, rights)[:1]

    pipe = Pipeline(rig=rig(160, 96), matcher=Short())
    with pytest.raises(InputError, match="2 images but 1 sparse"):
        pipe.complete_batch([f[0] for f in frames], [frames[0][1]])
    same = [frames[0], frames[0]]  # one padded size for sure
    with pytest.raises(PluginError, match="'batch-recorder'.*returned 1 disparity maps for 2 pairs"):
        pipe.complete_batch([f[0] for f in same], [f[1] for f in same])
