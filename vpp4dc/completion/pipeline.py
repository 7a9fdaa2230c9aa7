"""The completion pipeline: rig + pattern + projector + matcher, each part swappable.

For an RGB image ``rgb`` ``(H, W, 3)``, a sparse depth ``sparse_depth`` ``(H, W)`` in metres
and the camera matrix ``K``:

```text
pipe = Pipeline(rig=VirtualRig(Intrinsics.from_matrix(K), baseline=0.54), matcher="sgm")
out = pipe.complete(rgb, sparse_depth)          # out.depth: (H, W) metres
outs = pipe.complete_batch([(rgb, sparse_depth), (rgb2, sparse_depth2, K2)])  # K2: its own Intrinsics
variant = attrs.evolve(pipe, pattern="adaptive")   # or AdaptivePattern(patch_size=3)
```

``matcher`` and ``pattern`` take a registered name ([`create_matcher`][vpp4dc.matching.registry.create_matcher]
/ [`create_pattern`][vpp4dc.matching.registry.create_pattern] with their default options) or an object.

Depth <-> disparity goes through the rig ([`VirtualRig.depth_to_disparity`][vpp4dc.geometry.rig.VirtualRig.depth_to_disparity],
[`VirtualRig.disparity_to_depth`][vpp4dc.geometry.rig.VirtualRig.disparity_to_depth]), so a degenerate matcher output gives NaN, never inf.
A matcher depth outside the plausible range of the frame's hints
([`plausible_depth_range`][vpp4dc.completion.pipeline.plausible_depth_range]) is no estimate either, and a frame where the matcher leaves no
usable estimate at all is an error, never an all-NaN or all-zero depth map.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.completion.baselines import nearest_interpolation
from vpp4dc.completion.confidence import pipeline_confidence, split_uncertainty
from vpp4dc.completion.contract_watch import contract_issues, first_call, input_fingerprint
from vpp4dc.completion.ensemble import Ensemble, EnsembleResult, as_ensemble, fuse_median
from vpp4dc.completion.fusion import Fusion
from vpp4dc.errors import InputError, PluginError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.geometry.hints import Hints
from vpp4dc.matching.matcher import BatchStereoMatcher, MatcherInfo, StereoMatcher, check_disparity_output
from vpp4dc.projection.pattern import Pattern, RandomPattern
from vpp4dc.projection.projector import Projector, VirtualPair, VirtualPatternProjector
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.geometry.units import MIN_DISPARITY_PX, HintFit, check_depth_scale, hint_fit
from vpp4dc.validation import as_depth_map, as_image, same_shape


@attrs.frozen(eq=False)
class Completion:
    """The result of [`Pipeline.complete`][vpp4dc.completion.pipeline.Pipeline.complete] (arrays in the image's own orientation).

    Attributes:
        depth: ``(H, W)`` float32 dense depth in metres (NaN only where nothing could be
            estimated at all, e.g. no hints).
        disparity: ``(H, W)`` float32 disparity of the virtual rig in pixels, NaN where the
            matcher gave no usable estimate (NaN, 0, beyond the padded pair's width, so
            small that ``b·f / d`` overflows float32, or a depth outside ``depth_range``).
        valid: ``(H, W)`` bool, pixels where the matcher itself gave a usable estimate
            (``== isfinite(disparity)``; the rest of ``depth`` was filled from the nearest
            estimate when ``fill_holes`` is on).
        pair: the virtual pair the matcher saw (canonical orientation, padded).
        hints: the hints (canonical orientation).
        timings: seconds per stage: ``hints``, ``project``, ``match``, ``total``.
        dropped_hints: hints not painted because their disparity exceeds the matcher's
            ``max_disparity`` or the image width along the baseline (a warning says so).
        depth_range: ``(near, far)`` metres, the plausible depth range of this frame's hints
            ([`plausible_depth_range`][vpp4dc.completion.pipeline.plausible_depth_range]); matcher depths outside it are no estimate. None
            when the matcher was not run (no hints).
        issues: the warnings this frame raised about its inputs (dropped hints, hints out of
            the rig's range with the baselines that would fit, a suspicious depth unit), as
            issued with ``RuntimeWarning``; [`require_depth`][vpp4dc.completion.pipeline.require_depth] quotes them.
        confidence: ``(H, W)`` float32 in [0, 1], how far to trust each pixel of ``depth``
            (higher = more trustworthy; 0 where ``depth`` is NaN):
            [`confidence_map`][vpp4dc.completion.confidence.confidence_map] of the hints, the matcher's estimates and, when
            present, the left-right check (``lr_check``) and the matcher's own uncertainty.
            Every pipeline fills it; None only for a Completion built by hand.
        ensemble: with ``Pipeline(ensemble=N)``, the members' spread, count and depths
            ([`EnsembleResult`][vpp4dc.completion.ensemble.EnsembleResult]); None for a single run.
    """

    depth: NDArray[np.float32]
    disparity: NDArray[np.float32]
    valid: NDArray[np.bool_]
    pair: VirtualPair | None
    hints: Hints
    timings: dict[str, float]
    dropped_hints: int = 0
    depth_range: tuple[float, float] | None = None
    issues: tuple[str, ...] = ()
    confidence: NDArray[np.float32] | None = None
    ensemble: EnsembleResult | None = None


#: :func:`plausible_depth_range` widens the hints' depth range by ``k = max(PLAUSIBLE_MIN_FACTOR,
#: PLAUSIBLE_COUNT_FACTOR / n_hints)``. Chosen from real frames (KITTI DC, DDAD, NYU in
#: docs/robustness.md): over 50 random draws of n hints from the ground truth, the farthest
#: ground-truth depth was at most 34x the farthest hint for n = 5 (DDAD, lidar to 225 m),
#: 8x for n = 20, 3.1x for n = 100 and 1.3x for n = 1000, and the nearest at most 3.5x nearer
#: than the nearest hint (NYU, n = 5); k = 80, 20, 4 and 3 leave a margin of 2x or more.
PLAUSIBLE_MIN_FACTOR = 3.0
PLAUSIBLE_COUNT_FACTOR = 400.0


def plausible_depth_range(hint_depths: Any) -> tuple[float, float]:
    """``(near, far)`` metres: the depths a completion may hold, given the frame's hint depths.

    ``near = min(hints) / k`` and ``far = max(hints) * k`` with ``k = max(3, 400 / n_hints)``
    (see `PLAUSIBLE_COUNT_FACTOR`): few hints say little about the scene's extent, so
    the range is wide (``k = 80`` for 5 hints), many hints bound it to 3x their own range. A
    matcher depth outside it (a near-zero disparity in the sky giving kilometres, 3e38 px
    giving 1e-36 m) counts as no estimate.

    Args:
        hint_depths: the hints' depths in metres, any shape, every value finite and > 0.

    Raises:
        InputError: no hint, or a hint that is not finite and > 0.

    ```pycon
    >>> plausible_depth_range([2.0, 10.0])   # 2 hints: k = 200
    (0.01, 2000.0)

    ```
    """
    z = np.asarray(hint_depths, dtype=np.float64).ravel()
    if z.size == 0 or not np.isfinite(z).all() or (z <= 0).any():
        raise InputError("hint_depths: need at least one hint, every depth finite and > 0")
    k = max(PLAUSIBLE_MIN_FACTOR, PLAUSIBLE_COUNT_FACTOR / z.size)
    return float(z.min() / k), float(z.max() * k)


@attrs.define(eq=False)
class _Frame:
    """One frame between the pipeline's steps: its inputs, hints, pair and matcher inputs."""

    depth: NDArray[np.float32]
    hints: Hints
    dropped: int
    t_start: float
    hints_s: float
    pair: VirtualPair | None = None
    context: NDArray[np.float32] | None = None
    hint_map: NDArray[np.float32] | None = None
    project_s: float = 0.0
    issues: list[str] = attrs.Factory(list)
    fingerprint: tuple[int | None, ...] | None = None  # of the matcher's inputs, on its first frame


def _check_rig(instance: object, attribute: attrs.Attribute, value: object) -> None:
    if not isinstance(value, VirtualRig):
        raise InputError(f"rig: expected a VirtualRig(intrinsics, baseline), got {type(value).__name__} {value!r:.60}")


def _matcher_from_name(value: Any) -> Any:
    """``create_matcher(value)`` for a registered name (UnknownNameError lists the installed
    ones), anything else as it is (the validator checks it)."""
    if isinstance(value, str):
        from vpp4dc.matching.registry import create_matcher

        return create_matcher(value)
    return value


def _pattern_from_name(value: Any) -> Any:
    """``create_pattern(value)`` for a registered name, anything else as it is."""
    if isinstance(value, str):
        from vpp4dc.matching.registry import create_pattern

        return create_pattern(value)
    return value


def _check_matcher(instance: object, attribute: attrs.Attribute, value: object) -> None:
    if not isinstance(getattr(value, "info", None), MatcherInfo) or not callable(getattr(value, "compute", None)):
        raise InputError(f"matcher: {type(value).__name__} is not a StereoMatcher (it needs an `info` "
                         "MatcherInfo and a `compute(left, right, *, context=None)` method); "
                         "use create_matcher(name)")


def _check_part(kind: type, what: str) -> Any:
    def check(instance: object, attribute: attrs.Attribute, value: object) -> None:
        if not isinstance(value, kind):
            raise InputError(f"{attribute.name}: expected a {what}, got {type(value).__name__} {value!r:.60}")
    return check


def _check_fusion(instance: object, attribute: attrs.Attribute, value: object) -> None:
    if value is not None and not isinstance(value, Fusion):
        raise InputError(f"fusion: expected None or a Fusion(), got {type(value).__name__} {value!r:.60}")


def _seed(instance: object, attribute: attrs.Attribute, value: int) -> None:
    if not isinstance(value, (int, np.integer)) or value < 0:
        raise InputError(f"seed: must be an integer >= 0, got {value!r}")


def hint_map(pair: VirtualPair, hints: Hints) -> NDArray[np.float32]:
    """``(Hp, Wp)`` float32 map of the hints' virtual disparities in the padded pair's
    reference view (the columns shifted by ``pair.pad_left``), NaN where there is no hint:
    what a matcher with ``info.uses_hints`` receives as ``hints=``."""
    out = np.full(pair.padded_shape, np.nan, dtype=np.float32)
    out[hints.y, hints.x.astype(np.int64) + pair.pad_left] = hints.disparity
    return out


@attrs.frozen
class Pipeline:
    """Depth completion as virtual stereo.

    Attributes:
        rig: the virtual rig (intrinsics, baseline, direction).
        matcher: any [`StereoMatcher`][vpp4dc.matching.matcher.StereoMatcher], or the registered name of
            one (``"sgm"``, ``"onnx"``, ...: built by
            [`create_matcher`][vpp4dc.matching.registry.create_matcher] with its default options; an
            unknown name is an [`UnknownNameError`][vpp4dc.errors.UnknownNameError] listing the installed ones).
        pattern: what to paint (default: random 5×5), a
            [`Pattern`][vpp4dc.projection.pattern.Pattern] or a registered name (``"random"``,
            ``"rgb"``, ``"adaptive"``: [`create_pattern`][vpp4dc.matching.registry.create_pattern]).
        projector: how to paint it (default: [`VirtualPatternProjector`][vpp4dc.projection.projector.VirtualPatternProjector]).
        seed: seed of the ``numpy.random.Generator`` made for every call, so the same inputs
            give the same output.
        fill_holes: fill pixels the matcher leaves without estimate from the nearest estimate
            (ignored when ``fusion`` is set).
        fusion: optional [`Fusion`][vpp4dc.completion.fusion.Fusion] of the matcher's depth with the
            interpolated hints (e.g. ``Fusion()`` fills the matcher's holes from linear
            interpolation of the hints instead of the nearest estimate; ``Fusion(radius=2)``
            also hands pixels farther than 2 px from every hint to the interpolation).
        lr_check: also run the matcher on the mirrored virtual pair and fold the left-right
            difference into ``Completion.confidence`` (doubles the matcher's time; matchers
            that read the RGB context or the hints are not mirrored and skip it).
        ensemble: test-time ensemble: None or 1 = one run; N (or an
            [`Ensemble`][vpp4dc.completion.ensemble.Ensemble]) runs N seeded variants of each frame and fuses
            their depths by the per-pixel median (``Completion.ensemble`` keeps the spread).
    """

    rig: VirtualRig = attrs.field(validator=_check_rig)
    matcher: StereoMatcher = attrs.field(converter=_matcher_from_name, validator=_check_matcher)
    pattern: Pattern = attrs.field(factory=RandomPattern, converter=_pattern_from_name,
                                   validator=_check_part(Pattern, "Pattern (e.g. RandomPattern() or \"random\")"))
    projector: Projector = attrs.field(factory=VirtualPatternProjector,
                                       validator=_check_part(Projector, "Projector (e.g. VirtualPatternProjector())"))
    seed: int = attrs.field(default=0, validator=_seed)
    fill_holes: bool = True
    fusion: Fusion | None = attrs.field(default=None, validator=_check_fusion)
    lr_check: bool = attrs.field(default=False, converter=lambda v: bool(v) if isinstance(v, np.bool_) else v,
                                 validator=_check_part(bool, "bool (True: also match the mirrored pair)"))
    ensemble: Ensemble | None = attrs.field(default=None, converter=as_ensemble)

    def _inputs(
        self, image: Any, sparse_depth: Any
    ) -> tuple[NDArray[np.float32] | None, NDArray[np.float32]]:
        depth = as_depth_map(sparse_depth, "sparse_depth")
        self.rig.intrinsics.check_image(depth.shape, "rig.intrinsics")
        img = None
        if image is not None:
            img = as_image(image, "image")
            same_shape(img.shape, depth.shape, "image", "sparse_depth")
            if img.shape[2] == 1:
                img = np.repeat(img, 3, axis=2)
        elif self.pattern.needs_image:
            raise InputError(f"pattern {type(self.pattern).__name__} needs the RGB image, but image=None")
        return img, depth

    def hints_from_depth(self, sparse_depth: Any) -> Hints:
        """Canonical-orientation hints from an ``(H, W)`` sparse depth map in metres (0 = none)."""
        return self._canonical_hints(as_depth_map(sparse_depth, "sparse_depth"))

    def _canonical_hints(self, depth: NDArray[np.float32]) -> Hints:
        """The hints of a checked ``(H, W)`` depth map (m); only the depths > 0 are converted."""
        return Hints.from_depth_map(self.rig.to_canonical(depth), lambda z: self.rig.depth_to_disparity(z, dtype=np.float64))

    def project(self, image: Any, sparse_depth: Any) -> VirtualPair:
        """The virtual pair for ``image`` ``(H, W, 3)`` (or None) and ``sparse_depth`` ``(H, W)`` m."""
        img, depth = self._inputs(image, sparse_depth)
        hints = self.hints_from_depth(depth)
        return self._project(img, hints)

    def _project(self, img: NDArray[np.float32] | None, hints: Hints) -> VirtualPair:
        canon = None if img is None else np.ascontiguousarray(self.rig.to_canonical(img))
        rng = np.random.default_rng(self.seed)
        return self.projector.project(hints, self.pattern, canon, rng, divisor=self.matcher.info.divisor)

    def with_intrinsics(self, intrinsics: Intrinsics | None) -> Pipeline:
        """This pipeline with the rig's intrinsics replaced (``self`` when None or equal)."""
        if intrinsics is None:
            return self
        if not isinstance(intrinsics, Intrinsics):
            raise InputError(f"intrinsics: expected None or an Intrinsics(fx, fy, cx, cy), got "
                             f"{type(intrinsics).__name__} (read a K file with read_intrinsics, or "
                             "Intrinsics.from_matrix(K))")
        if intrinsics == self.rig.intrinsics:
            return self
        return attrs.evolve(self, rig=attrs.evolve(self.rig, intrinsics=intrinsics))

    def complete(self, image: Any, sparse_depth: Any, intrinsics: Intrinsics | None = None) -> Completion:
        """Dense depth from ``image`` and ``sparse_depth``.

        Args:
            image: ``(H, W, 3)`` RGB (uint8, uint16 or float 0..255), ``(H, W)`` grey, or None
                (only with patterns that do not read the image).
            sparse_depth: ``(H, W)`` float depth in metres, 0 = no hint. NaN, inf and
                negative values are errors.
            intrinsics: this frame's camera, when it is not the rig's (the rig's baseline and
                direction are kept); None: ``rig.intrinsics``.

        Returns:
            A [`Completion`][vpp4dc.completion.pipeline.Completion]. With no hints at all, every pixel is invalid (NaN depth,
            ``valid`` all False) and a warning says so; the matcher is not run. Hints whose
            disparity exceeds the matcher's ``max_disparity`` (or the image width) are dropped
            with a warning and counted in ``dropped_hints``. A matcher disparity that gives no
            usable depth counts as no estimate (``valid`` False, NaN in ``disparity``): 0,
            NaN, one larger than the padded pair's width along the baseline (a match outside
            the target view, e.g. 3e38), one so small that ``b·f / d`` overflows float32
            (e.g. 1e-40) and one whose depth lies outside the plausible range of the hints
            (``Completion.depth_range``, [`plausible_depth_range`][vpp4dc.completion.pipeline.plausible_depth_range]). The depth is
            therefore finite and within that range (or, with ``fusion``, from the hints).

        Raises:
            InputError: bad image or depth (shape, dtype, NaN/inf/negative depth), a principal
                point outside the image, a focal length no pinhole camera has for the image
                (e.g. in mm), hint depths no sensor measures (a median or any hint beyond
                100 km, see [`vpp4dc.geometry.units`][vpp4dc.geometry.units]), a rig where every hint's virtual
                disparity is below 1 px (the message names the baselines that fit), or a
                frame a fixed-size matcher does not accept. Suspicious units (a median depth
                outside 1 mm .. 1000 m, most hints below 1 px or beyond the matcher's range)
                are a ``RuntimeWarning``, also kept in ``Completion.issues``.
            PluginError: the matcher's output breaks the contract, or leaves no usable
                estimate at all (all NaN, 0, or implausible depths): names the matcher and its
                distribution; an all-invalid depth map is never returned for a frame with hints.
        """
        pipe = self.with_intrinsics(intrinsics)
        if pipe.ensemble is not None:
            return pipe._complete_ensemble(image, sparse_depth, pipe.ensemble)
        frame = pipe._prepare(image, sparse_depth)
        if frame.pair is None:
            return pipe._empty(frame)
        t0 = time.perf_counter()
        raw = pipe._compute_one(frame)
        return pipe._finish(frame, raw, time.perf_counter() - t0)

    def complete_batch(self, frames: Sequence[Any], sparse_depths: Sequence[Any] | None = None) -> list[Completion]:
        """[`complete`][vpp4dc.completion.pipeline.Pipeline.complete] for several frames, batching the matcher where it can.

        Frames whose padded virtual pairs share a size (frames of one image size usually do
        with a matcher whose ``info.divisor`` is 8 or 32, as the networks') go to the matcher
        in one ``compute_batch`` call when it implements
        [`BatchStereoMatcher`][vpp4dc.matching.matcher.BatchStereoMatcher], whatever their intrinsics; other
        frames (and every frame with a matcher that does not) go through ``compute`` one by one.
        The results equal ``[complete(*frame) for frame in frames]`` (up to the matcher's own
        batch-vs-single agreement); ``timings["match"]`` is each frame's share of its batch.

        Args:
            frames: one entry per frame: a tuple ``(image, sparse_depth)`` or ``(image,
                sparse_depth, intrinsics)`` (each as for [`complete`][vpp4dc.completion.pipeline.Pipeline.complete]; intrinsics None =
                the rig's), or a sample with ``image``, ``sparse_depth`` and ``intrinsics``
                attributes (a [`DatasetSample`][vpp4dc.datasets.sample.DatasetSample], ``motorcycle()``). The
                rig's baseline and direction apply to every frame (a sample's suggested
                ``baseline`` is not used). Or, with ``sparse_depths``, the images alone.
            sparse_depths: the older form ``complete_batch(images, sparse_depths)``: one
                ``(H, W)`` sparse depth in metres per image, the rig's intrinsics for all.

        Returns:
            One [`Completion`][vpp4dc.completion.pipeline.Completion] per frame, in order.

        Raises:
            InputError: as [`complete`][vpp4dc.completion.pipeline.Pipeline.complete], a frame that is neither a tuple nor a sample, or
                ``images`` and ``sparse_depths`` differ in length.
            PluginError: as [`complete`][vpp4dc.completion.pipeline.Pipeline.complete], or ``compute_batch`` returned the wrong number of maps.

        ``pipe.complete_batch([(rgb, sparse), (rgb2, sparse2, K2)])`` gives two completions, the
        second with camera ``K2`` (docs/five_steps.py, step 5, runs one).
        """
        parts = self._batch_frames(frames, sparse_depths)
        if self.ensemble is not None:  # each frame's members are batched together instead
            return [pipe.complete(image, depth) for pipe, image, depth in parts]
        prepared = [(pipe, pipe._prepare(image, depth)) for pipe, image, depth in parts]
        results: list[Completion | None] = [None] * len(prepared)
        groups: dict[tuple[int, int], list[int]] = {}
        for i, (pipe, frame) in enumerate(prepared):
            if frame.pair is None:
                results[i] = pipe._empty(frame)
            else:
                groups.setdefault(frame.pair.padded_shape, []).append(i)
        for indices in groups.values():
            group = [prepared[i][1] for i in indices]
            t0 = time.perf_counter()
            raws = self._match_group(group)
            share = (time.perf_counter() - t0) / len(group)
            for i, frame, raw in zip(indices, group, raws):
                results[i] = prepared[i][0]._finish(frame, raw, share)
        return [r for r in results if r is not None]

    def _batch_frames(self, frames: Sequence[Any], sparse_depths: Sequence[Any] | None) -> list[tuple[Pipeline, Any, Any]]:
        """``(pipeline with the frame's intrinsics, image, sparse depth)`` per frame of
        [`complete_batch`][vpp4dc.completion.pipeline.Pipeline.complete_batch]."""
        if isinstance(frames, np.ndarray) or not isinstance(frames, Sequence) or isinstance(frames, (str, bytes)):
            raise InputError(f"complete_batch: frames must be a list of (image, sparse_depth[, intrinsics]) tuples "
                             f"or samples, got {type(frames).__name__}")
        if sparse_depths is not None:
            if len(frames) != len(sparse_depths):
                raise InputError(f"complete_batch: {len(frames)} images but {len(sparse_depths)} sparse depth maps")
            return [(self, image, depth) for image, depth in zip(frames, sparse_depths)]
        out: list[tuple[Pipeline, Any, Any]] = []
        for i, frame in enumerate(frames):
            if isinstance(frame, tuple) and len(frame) in (2, 3):
                image, depth, intrinsics = (*frame, None) if len(frame) == 2 else frame
            elif hasattr(frame, "sparse_depth") and hasattr(frame, "image"):
                image, depth, intrinsics = frame.image, frame.sparse_depth, getattr(frame, "intrinsics", None)
            else:
                got = f"a tuple of {len(frame)}" if isinstance(frame, tuple) else type(frame).__name__
                raise InputError(f"complete_batch: frame {i} must be (image, sparse_depth), (image, sparse_depth, "
                                 f"intrinsics) or a sample with .image and .sparse_depth, got {got} (for two lists, "
                                 "complete_batch(images, sparse_depths))")
            out.append((self.with_intrinsics(intrinsics), image, depth))
        return out

    def _match_group(self, group: list[_Frame]) -> list[Any]:
        """The matcher's raw outputs for frames whose pairs share one padded size."""
        pairs = [f.pair for f in group if f.pair is not None]
        if len(pairs) < 2 or not isinstance(self.matcher, BatchStereoMatcher) or self.matcher.info.gives_uncertainty:
            return [self._compute_one(f) for f in group if f.pair is not None]
        info = self.matcher.info
        options: dict[str, Any] = {}
        if info.uses_context:
            options["contexts"] = [f.context for f in group]
        if info.uses_hints:
            options["hints"] = [f.hint_map for f in group]
        if info.adapts_range:
            options["disparity_ranges"] = [(float(f.hints.disparity.min()), float(f.hints.disparity.max())) for f in group]
        raws = list(self.matcher.compute_batch([p.left for p in pairs], [p.right for p in pairs], **options))
        if len(raws) != len(pairs):
            from vpp4dc.matching.registry import matcher_origin

            origin = matcher_origin(info.name)
            raise PluginError(f"matcher {info.name!r}" + (f" (from distribution {origin!r})" if origin else "")
                              + f": compute_batch returned {len(raws)} disparity maps for {len(pairs)} pairs")
        return raws

    def _prepare(self, image: Any, sparse_depth: Any) -> _Frame:
        """Check the inputs, make the hints, drop unreachable ones, paint the pair (None when no
        hint is left) and prepare the context and hint map the matcher reads."""
        t_start = time.perf_counter()
        img, depth = self._inputs(image, sparse_depth)
        info = self.matcher.info
        caught: list[warnings.WarningMessage] = []
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                hints, dropped = self._checked_hints(depth, info)
        finally:  # re-issued from here (error or not), so that they point at the caller
            for w in caught:
                warnings.warn(w.message, w.category, stacklevel=3)
        issues = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
        t_hints = time.perf_counter()
        frame = _Frame(depth=depth, hints=hints, dropped=dropped, t_start=t_start, hints_s=t_hints - t_start,
                       issues=issues)
        if len(hints) == 0:
            why = "all zero" if not dropped else f"all {dropped} beyond the matcher's range"
            message = f"sparse_depth has no valid hint ({why}): the completion is all invalid"
            frame.issues.append(message)
            warnings.warn(message, RuntimeWarning, stacklevel=3)
            return frame
        pair = self._project(img, hints)
        if info.uses_context:
            if img is None:
                raise InputError(f"matcher {info.name!r} uses the RGB context, but image=None")
            frame.context = pair.pad(np.ascontiguousarray(self.rig.to_canonical(img)), mode="edge").astype(np.float32)
        if info.fixed_size is not None and pair.padded_shape != tuple(info.fixed_size):
            raise InputError(
                f"matcher {info.name!r} only accepts inputs of size {tuple(info.fixed_size)} (H, W), but the "
                f"padded virtual pair is {pair.padded_shape}: resize or crop the frame, or use a dynamic-shape matcher"
            )
        if info.uses_hints:
            frame.hint_map = hint_map(pair, hints)
        frame.pair = pair
        frame.project_s = time.perf_counter() - t_hints
        if first_call(self.matcher):  # contract watch: did compute write to its inputs?
            frame.fingerprint = input_fingerprint(self._matcher_inputs(frame))
        return frame

    def _matcher_inputs(self, frame: _Frame) -> list[Any]:
        """``(left, right, context, hints)`` as the matcher receives them (None where not passed)."""
        assert frame.pair is not None
        return [frame.pair.left, frame.pair.right, frame.context, frame.hint_map if self.matcher.info.uses_hints else None]

    def _call_options(self, frame: _Frame) -> dict[str, Any]:
        """``compute``'s keyword arguments: ``context`` always, ``hints`` for ``info.uses_hints``
        only (so that matchers written before ``hints=`` joined the protocol keep working)."""
        options: dict[str, Any] = {"context": frame.context}
        if self.matcher.info.uses_hints:
            options["hints"] = frame.hint_map
        if self.matcher.info.adapts_range:  # the hints' disparity range, to narrow the search
            options["disparity_range"] = (float(frame.hints.disparity.min()), float(frame.hints.disparity.max()))
        return options

    def _compute_one(self, frame: _Frame) -> Any:
        """The matcher's raw output for one frame: ``compute``'s disparity, or
        ``(disparity, uncertainty)`` from ``compute_with_uncertainty`` for a matcher whose
        ``info.gives_uncertainty``."""
        assert frame.pair is not None
        if self.matcher.info.gives_uncertainty:
            return self.matcher.compute_with_uncertainty(  # type: ignore[attr-defined]
                frame.pair.left, frame.pair.right, **self._call_options(frame))
        return self.matcher.compute(frame.pair.left, frame.pair.right, **self._call_options(frame))

    def _complete_ensemble(self, image: Any, sparse_depth: Any, ensemble: Ensemble) -> Completion:
        """``complete`` with `Pipeline.ensemble`: prepare every member's pair, match them
        (batched by padded size), fuse the members' usable depths by the median and finish the
        fused disparity as member 0's frame (fill, fusion, confidence)."""
        members = ensemble.member_pipelines(self)
        frames = [members[0]._prepare(image, sparse_depth)]
        if frames[0].pair is None:
            return members[0]._empty(frames[0])
        with warnings.catch_warnings():  # member 0 has said what the inputs' issues are
            warnings.simplefilter("ignore", RuntimeWarning)
            frames += [m._prepare(image, sparse_depth) for m in members[1:]]
        t0 = time.perf_counter()
        groups: dict[tuple[int, int], list[int]] = {}
        for i, f in enumerate(frames):
            if f.pair is not None:
                groups.setdefault(f.pair.padded_shape, []).append(i)
        raws: dict[int, Any] = {}
        for indices in groups.values():
            raws.update(zip(indices, self._match_group([frames[i] for i in indices])))
        match_s = time.perf_counter() - t0
        depths, uncertainties, errors = [], [], []
        for i in sorted(raws):
            raw, uncertainty = split_uncertainty(raws[i], self.matcher.info, frames[i].pair.padded_shape)
            try:
                depths.append(members[i]._member_depth(frames[i], raw))
            except PluginError as exc:  # this member gave nothing usable: the others may have
                errors.append(exc)
                continue
            if uncertainty is not None and frames[i].pair.padded_shape == frames[0].pair.padded_shape:
                uncertainties.append(uncertainty)
        if not depths:
            raise errors[0]
        fused, spread, count = fuse_median(depths)
        first, base = members[0], frames[0].pair  # the fused depth is finished in member 0's rig
        disparity = first.rig.depth_to_disparity(np.where(count > 0, fused, 0.0), dtype=np.float32, invalid=np.nan)
        raw_fused: Any = base.pad(np.ascontiguousarray(first.rig.to_canonical(disparity)), mode="edge")
        if self.matcher.info.gives_uncertainty and uncertainties:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                raw_fused = (raw_fused, np.nanmedian(np.stack(uncertainties), axis=0).astype(np.float32))
        result = first._finish(frames[0], raw_fused, match_s, spread=np.where(count > 1, spread, np.nan))
        stats = EnsembleResult(members=len(depths), spread=spread, count=count, depths=np.stack(depths))
        return attrs.evolve(result, ensemble=stats)

    def _member_depth(self, frame: _Frame, raw: Any) -> NDArray[np.float32]:
        """``(H, W)`` float32 usable depth (m, NaN = none) of one ensemble member's raw disparity."""
        from vpp4dc.matching.registry import matcher_origin

        assert frame.pair is not None
        info = self.matcher.info
        disp_canon = check_disparity_output(raw, frame.pair.padded_shape, info.name, matcher_origin(info.name))
        disparity = np.array(self.rig.from_canonical(frame.pair.crop(disp_canon)), dtype=np.float32)
        return self._usable_depth(disparity, frame)[0]

    def _empty(self, frame: _Frame) -> Completion:
        """The all-invalid completion of a frame without any hint (the matcher is not run)."""
        h, w = frame.depth.shape
        nan = np.full((h, w), np.nan, dtype=np.float32)
        timings = {"hints": frame.hints_s, "project": 0.0, "match": 0.0,
                   "total": time.perf_counter() - frame.t_start}
        return Completion(nan, nan.copy(), np.zeros((h, w), bool), None, frame.hints, timings, frame.dropped,
                          issues=tuple(frame.issues), confidence=np.zeros((h, w), np.float32))

    def _finish(self, frame: _Frame, raw: Any, match_s: float, spread: NDArray[np.float32] | None = None) -> Completion:
        """Check the matcher's output, crop it back, convert it to depth and fill or fuse."""
        from vpp4dc.matching.registry import matcher_origin

        assert frame.pair is not None
        t0 = time.perf_counter()
        info = self.matcher.info
        raw, uncertainty = split_uncertainty(raw, info, frame.pair.padded_shape)
        disp_canon = check_disparity_output(raw, frame.pair.padded_shape, info.name, matcher_origin(info.name))
        frame.issues += contract_issues(self.matcher, frame.fingerprint, self._matcher_inputs(frame), disp_canon)
        disparity = np.array(self.rig.from_canonical(frame.pair.crop(disp_canon)), dtype=np.float32)
        depth_out, valid, depth_range = self._usable_depth(disparity, frame)
        if self.fusion is not None:
            depth_out = self.fusion(depth_out, frame.depth)
        elif self.fill_holes and valid.any() and not valid.all():
            depth_out = nearest_interpolation(np.where(valid, depth_out, 0).astype(np.float32))
        confidence = pipeline_confidence(self, frame.pair, disp_canon, uncertainty, frame.depth, depth_out, valid,
                                         self._call_options(frame), spread=spread)  # its time (and lr_check's) is in "total"
        timings = {"hints": frame.hints_s, "project": frame.project_s, "match": match_s}
        timings["total"] = sum(timings.values()) + (time.perf_counter() - t0)
        return Completion(depth_out.astype(np.float32, copy=False), disparity, valid, frame.pair, frame.hints,
                          timings, frame.dropped, depth_range, tuple(frame.issues), confidence=confidence)

    def _usable_depth(
        self, disparity: NDArray[np.float32], frame: _Frame
    ) -> tuple[NDArray[np.float32], NDArray[np.bool_], tuple[float, float]]:
        """``(depth (H, W) m, valid (H, W), (near, far) m)`` of the matcher's cropped disparity
        (set to NaN in place where unusable); [`PluginError`][vpp4dc.errors.PluginError] when no pixel is usable."""
        from vpp4dc.matching.registry import matcher_origin

        width = frame.pair.padded_shape[1] if frame.pair is not None else disparity.shape[1]
        hint_depth = self.rig.disparity_to_depth(frame.hints.disparity, dtype=np.float64)
        near, far = plausible_depth_range(hint_depth)
        raw_valid = np.isfinite(disparity) & (disparity > 0)
        disparity[disparity > width] = np.nan  # a match outside the target view
        with np.errstate(invalid="ignore"):
            depth = self.rig.disparity_to_depth(disparity, dtype=np.float32, invalid=np.nan)
            valid = np.isfinite(depth) & (depth >= near) & (depth <= far)
        depth[~valid] = np.nan
        disparity[~valid] = np.nan
        if not valid.any():
            info = self.matcher.info
            origin = matcher_origin(info.name)
            who = f"matcher {info.name!r}" + (f" (from distribution {origin!r})" if origin else "")
            n_out = int(raw_valid.sum())
            raise PluginError(
                f"{who} gave no usable disparity for this frame: {disparity.size - n_out} of {disparity.size} pixels "
                f"NaN or 0, {n_out} outside the plausible depth range {near:.3g}..{far:.3g} m of the "
                f"{len(frame.hints)} hints ({hint_depth.min():.3g}..{hint_depth.max():.3g} m) or beyond the "
                "pair's width; nothing valid is left (check the matcher, its weights and the baseline)"
            )
        return depth, valid, (near, far)

    def _checked_hints(self, depth: NDArray[np.float32], info: MatcherInfo) -> tuple[Hints, int]:
        """The frame's hints after the unit checks, without those the matcher cannot reach.

        The hint depths must look like metres ([`check_depth_scale`][vpp4dc.geometry.units.check_depth_scale]);
        a frame where every hint's disparity is below
        `MIN_DISPARITY_PX` (a baseline of 1e-4 m, depths in mm)
        is an [`InputError`][vpp4dc.errors.InputError] naming the baselines that would fit, one where most are a
        warning; hints above the matcher's reach are dropped (`_drop_unreachable`).
        """
        flat = depth.ravel()
        check_depth_scale(np.take(flat, np.flatnonzero(flat > 0)), "sparse_depth")  # (faster than depth[depth > 0])
        hints = self._canonical_hints(depth)  # depth is already checked: no second as_depth_map
        if len(hints) == 0 and (depth > 0).any():
            raise InputError(f"sparse_depth: none of the {int((depth > 0).sum())} hints has a representable virtual "
                             f"disparity (baseline x focal = {self.rig.bf:.3g} m px underflows): check the baseline "
                             "and the focal length")
        width = float(hints.shape[1])
        limit = min(width, float(info.max_disparity)) if info.max_disparity is not None else width
        fit = hint_fit(hints.disparity, self.rig.focal, self.rig.baseline, limit)
        if len(hints) and fit.below == 1.0:
            raise InputError(
                f"sparse_depth: every one of the {len(hints)} hints has a virtual disparity below "
                f"{MIN_DISPARITY_PX:g} px (the largest {fit.max_disparity:.3g} px, baseline {self.rig.baseline:g} m, "
                f"focal {self.rig.focal:g} px): no matcher can resolve them; {fit.advice()}"
            )
        if fit.below > 0.5:
            warnings.warn(f"{fit.below:.0%} of the {len(hints)} hints have a virtual disparity below "
                          f"{MIN_DISPARITY_PX:g} px (the matcher cannot resolve them); {fit.advice()}",
                          RuntimeWarning, stacklevel=2)
        return self._drop_unreachable(hints, info, fit)

    def _drop_unreachable(self, hints: Hints, info: MatcherInfo, fit: HintFit) -> tuple[Hints, int]:
        """Drop hints the matcher cannot match: disparity above ``info.max_disparity`` or above
        the canonical image width (a point so near that its target position lies left of the
        whole target view; painting it would pad the pair by more than the image width)."""
        width = float(hints.shape[1])
        own = info.max_disparity is not None and float(info.max_disparity) < width
        limit = float(info.max_disparity) if own and info.max_disparity is not None else width
        far = hints.disparity > limit
        dropped = int(far.sum())
        if not dropped:
            return hints, 0
        count = f"{dropped} of {len(hints)} hints have a disparity above"
        lead = (f"matcher {info.name!r}: {count} its max_disparity {limit:g} px" if own
                else f"{count} the image width along the baseline ({width:g} px)")
        nearer, nearest = self.rig.disparity_to_depth(np.array([limit, hints.disparity.max()]), dtype=np.float64)
        advice = (f"; {fit.advice()}" if fit.above > 0.5 else
                  "; lower the baseline or raise the matcher's range (or check the depth units)")
        warnings.warn(
            f"{lead} (nearer than {nearer:.3g} m, nearest {nearest:.3g} m): they are dropped, not painted{advice}",
            RuntimeWarning,
            stacklevel=2,
        )
        keep = ~far
        return Hints(y=hints.y[keep], x=hints.x[keep], disparity=hints.disparity[keep], shape=hints.shape), dropped


def require_depth(result: Completion, what: str = "the completion") -> None:
    """Raise [`InputError`][vpp4dc.errors.InputError] when ``result`` holds no usable depth (no finite depth > 0, as
    for a frame whose hints were all dropped), quoting the frame's `Completion.issues`.

    [`Pipeline.complete`][vpp4dc.completion.pipeline.Pipeline.complete] returns such an all-invalid completion with a warning;
    ``vpp4dc complete`` calls this before writing, so it exits 1 and writes nothing instead of
    an all-zero depth file.
    """
    depth = np.asarray(result.depth)
    if (np.isfinite(depth) & (depth > 0)).any():
        return
    why = "; ".join(result.issues) if result.issues else "every pixel is NaN or 0"
    raise InputError(f"{what} has no valid depth ({len(result.hints)} hints used, {result.dropped_hints} dropped): "
                     f"{why}")
