"""The completion pipeline: rig + pattern + projector + matcher, each part swappable.

>>> pipe = Pipeline(rig=VirtualRig(Intrinsics.from_matrix(K), baseline=0.54),
...                 matcher=create_matcher("sgm"))
>>> out = pipe.complete(rgb, sparse_depth)          # out.depth: (H, W) metres
>>> variant = attrs.evolve(pipe, pattern=AdaptivePattern())
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.completion.baselines import nearest_interpolation
from vpp4dc.errors import InputError
from vpp4dc.completion.fusion import Fusion
from vpp4dc.geometry.hints import Hints
from vpp4dc.matching.matcher import StereoMatcher, check_disparity_output
from vpp4dc.projection.pattern import Pattern, RandomPattern
from vpp4dc.projection.projector import Projector, VirtualPair, VirtualPatternProjector
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.validation import as_depth_map, as_image, same_shape


@attrs.frozen(eq=False)
class Completion:
    """The result of :meth:`Pipeline.complete` (arrays in the image's own orientation).

    Attributes:
        depth: ``(H, W)`` float32 dense depth in metres (NaN only where nothing could be
            estimated at all, e.g. no hints).
        disparity: ``(H, W)`` float32 disparity of the virtual rig in pixels, NaN where the
            matcher gave no estimate.
        valid: ``(H, W)`` bool, pixels where the matcher itself gave an estimate (the rest of
            ``depth`` was filled from the nearest estimate when ``fill_holes`` is on).
        pair: the virtual pair the matcher saw (canonical orientation, padded).
        hints: the hints (canonical orientation).
        timings: seconds per stage: ``hints``, ``project``, ``match``, ``total``.
        dropped_hints: hints not painted because their disparity exceeds the matcher's
            ``max_disparity`` or the image width along the baseline (a warning says so).
    """

    depth: NDArray[np.float32]
    disparity: NDArray[np.float32]
    valid: NDArray[np.bool_]
    pair: VirtualPair | None
    hints: Hints
    timings: dict[str, float]
    dropped_hints: int = 0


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
        matcher: any :class:`~vpp4dc.matching.matcher.StereoMatcher`.
        pattern: what to paint (default: random 5×5).
        projector: how to paint it (default: :class:`VirtualPatternProjector`).
        seed: seed of the ``numpy.random.Generator`` made for every call, so the same inputs
            give the same output.
        fill_holes: fill pixels the matcher leaves without estimate from the nearest estimate
            (ignored when ``fusion`` is set).
        fusion: optional :class:`~vpp4dc.completion.fusion.Fusion` of the matcher's depth with the
            interpolated hints (e.g. ``Fusion()`` fills the matcher's holes from linear
            interpolation of the hints instead of the nearest estimate; ``Fusion(radius=2)``
            also hands pixels farther than 2 px from every hint to the interpolation).
    """

    rig: VirtualRig
    matcher: StereoMatcher
    pattern: Pattern = attrs.field(factory=RandomPattern)
    projector: Projector = attrs.field(factory=VirtualPatternProjector)
    seed: int = attrs.field(default=0, validator=_seed)
    fill_holes: bool = True
    fusion: Fusion | None = None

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
        depth = as_depth_map(sparse_depth, "sparse_depth")
        disparity = np.zeros(depth.shape, dtype=np.float64)
        valid = depth > 0
        disparity[valid] = self.rig.bf / depth[valid].astype(np.float64)
        return Hints.from_disparity_map(np.ascontiguousarray(self.rig.to_canonical(disparity)))

    def project(self, image: Any, sparse_depth: Any) -> VirtualPair:
        """The virtual pair for ``image`` ``(H, W, 3)`` (or None) and ``sparse_depth`` ``(H, W)`` m."""
        img, depth = self._inputs(image, sparse_depth)
        hints = self.hints_from_depth(depth)
        return self._project(img, hints)

    def _project(self, img: NDArray[np.float32] | None, hints: Hints) -> VirtualPair:
        canon = None if img is None else np.ascontiguousarray(self.rig.to_canonical(img))
        rng = np.random.default_rng(self.seed)
        return self.projector.project(hints, self.pattern, canon, rng, divisor=self.matcher.info.divisor)

    def complete(self, image: Any, sparse_depth: Any) -> Completion:
        """Dense depth from ``image`` and ``sparse_depth``.

        Args:
            image: ``(H, W, 3)`` RGB (uint8, uint16 or float 0..255), ``(H, W)`` grey, or None
                (only with patterns that do not read the image).
            sparse_depth: ``(H, W)`` float depth in metres, 0 = no hint. NaN, inf and
                negative values are errors.

        Returns:
            A :class:`Completion`. With no hints at all, every pixel is invalid (NaN depth,
            ``valid`` all False) and a warning says so; the matcher is not run. Hints whose
            disparity exceeds the matcher's ``max_disparity`` (or the image width) are dropped
            with a warning and counted in ``dropped_hints``.

        Raises:
            InputError: bad image or depth (shape, dtype, NaN/inf/negative depth), a principal
                point outside the image, or a frame a fixed-size matcher does not accept.
            PluginError: the matcher's output breaks the contract (names the matcher and its
                distribution).
        """
        t_start = time.perf_counter()
        img, depth = self._inputs(image, sparse_depth)
        hints = self.hints_from_depth(depth)
        h, w = depth.shape
        info = self.matcher.info
        hints, dropped = self._drop_unreachable(hints, info)
        t_hints = time.perf_counter()
        if len(hints) == 0:
            why = "all zero" if not dropped else f"all {dropped} beyond the matcher's range"
            warnings.warn(f"sparse_depth has no valid hint ({why}): the completion is all invalid",
                          RuntimeWarning, stacklevel=2)
            nan = np.full((h, w), np.nan, dtype=np.float32)
            timings = {"hints": t_hints - t_start, "project": 0.0, "match": 0.0, "total": time.perf_counter() - t_start}
            return Completion(nan, nan.copy(), np.zeros((h, w), bool), None, hints, timings, dropped)
        pair = self._project(img, hints)
        t_project = time.perf_counter()
        context = None
        if info.uses_context:
            if img is None:
                raise InputError(f"matcher {info.name!r} uses the RGB context, but image=None")
            context = pair.pad(np.ascontiguousarray(self.rig.to_canonical(img)), mode="edge").astype(np.float32)
        if info.fixed_size is not None and pair.padded_shape != tuple(info.fixed_size):
            raise InputError(
                f"matcher {info.name!r} only accepts inputs of size {tuple(info.fixed_size)} (H, W), but the "
                f"padded virtual pair is {pair.padded_shape}: resize or crop the frame, or use a dynamic-shape matcher"
            )
        if getattr(info, "uses_hints", False):
            raw = self.matcher.compute(pair.left, pair.right, context=context, hints=hint_map(pair, hints))
        else:
            raw = self.matcher.compute(pair.left, pair.right, context=context)
        from vpp4dc.matching.registry import matcher_origin

        disp_canon = check_disparity_output(raw, pair.padded_shape, info.name, matcher_origin(info.name))
        t_match = time.perf_counter()
        disparity = np.ascontiguousarray(self.rig.from_canonical(pair.crop(disp_canon)), dtype=np.float32)
        valid = np.isfinite(disparity) & (disparity > 0)
        depth_out = np.full((h, w), np.nan, dtype=np.float32)
        depth_out[valid] = (self.rig.bf / disparity[valid].astype(np.float64)).astype(np.float32)
        if self.fusion is not None:
            depth_out = self.fusion(depth_out, depth)
        elif self.fill_holes and valid.any() and not valid.all():
            depth_out = nearest_interpolation(np.where(valid, depth_out, 0).astype(np.float32))
        t_end = time.perf_counter()
        timings = {
            "hints": t_hints - t_start,
            "project": t_project - t_hints,
            "match": t_match - t_project,
            "total": t_end - t_start,
        }
        return Completion(depth_out, disparity, valid, pair, hints, timings, dropped)

    def _drop_unreachable(self, hints: Hints, info: Any) -> tuple[Hints, int]:
        """Drop hints the matcher cannot match: disparity above ``info.max_disparity`` or above
        the canonical image width (a point so near that its target position lies left of the
        whole target view; painting it would pad the pair by more than the image width)."""
        width = float(hints.shape[1])
        limit, what = width, f"the image width along the baseline ({width:g} px)"
        if info.max_disparity is not None and float(info.max_disparity) < width:
            limit, what = float(info.max_disparity), f"matcher {info.name!r}'s max_disparity {info.max_disparity:g} px"
        far = hints.disparity > limit
        dropped = int(far.sum())
        if not dropped:
            return hints, 0
        warnings.warn(
            f"{dropped} of {len(hints)} hints have a disparity above {what} (nearer than "
            f"{self.rig.bf / limit:.3g} m, nearest {self.rig.bf / float(hints.disparity.max()):.3g} m): they are "
            "dropped, not painted; lower the baseline or raise the matcher's range (or check the depth units)",
            RuntimeWarning,
            stacklevel=3,
        )
        keep = ~far
        return Hints(y=hints.y[keep], x=hints.x[keep], disparity=hints.disparity[keep], shape=hints.shape), dropped
