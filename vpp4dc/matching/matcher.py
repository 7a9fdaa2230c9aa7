"""The ``StereoMatcher`` protocol every matcher plugin implements, its ``MatcherInfo``, and the
optional ``BatchStereoMatcher`` protocol.

Contract (checked by the pipeline on every call, and in full by ``vpp4dc.testing``):

* ``compute(left, right, *, context=None, hints=None)`` takes two float32 ``(H, W, C)``
  images with values in 0..255 (``C`` is 1 or 3; the same for both), left = reference view,
  right = target view displaced to the right, so a point at column ``x`` in ``left`` is at
  ``x - d`` in ``right``.
* It returns a float32 ``(H, W)`` disparity in pixels, referenced to ``left``, ``>= 0``
  (0 means "at infinity"; the pipeline treats it as no depth), with NaN where the matcher
  gives no estimate. No negative values, no inf.
* ``context`` is the real RGB image, float32 ``(H, W, 3)`` 0..255, aligned with ``left``;
  matchers whose ``info.uses_context`` is False must ignore it.
* ``hints`` is the hints' virtual disparity map, float32 ``(H, W)`` pixels aligned with
  ``left``, NaN (or 0) where there is no hint. The pipeline passes it only to matchers whose
  ``info.uses_hints`` is True (so matchers written before ``hints=`` joined the signature keep
  working); every matcher must accept ``hints=None`` (the conformance kit checks it).
* ``disparity_range`` is ``(lo, hi)``, the smallest and largest virtual disparity of the
  frame's hints in pixels (``0 < lo <= hi``). The pipeline passes it only to matchers whose
  ``info.adapts_range`` is True; such a matcher narrows its disparity search to that range plus
  its own margin (a cost-volume matcher then runs in time proportional to the narrower range).
  Its ``compute`` must accept ``disparity_range=None`` (search its full range). Batch matchers
  with ``adapts_range`` receive ``disparity_ranges=`` (one pair per frame).
* It never modifies its inputs.
* Matchers that can run several frames of one size at once also implement
  [`BatchStereoMatcher`][vpp4dc.matching.matcher.BatchStereoMatcher] (``compute_batch``); [`vpp4dc.completion.pipeline.Pipeline.complete_batch`][vpp4dc.completion.pipeline.Pipeline.complete_batch]
  uses it.
* ``info.name`` is the name the matcher is registered under (the registry's name is the
  single source: [`vpp4dc.matching.registry.create_matcher`][vpp4dc.matching.registry.create_matcher] raises ``PluginError`` when they differ).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError, PluginError


def _positive_int(instance: object, attribute: attrs.Attribute, value: int) -> None:
    if value < 1:
        raise ValueError(f"MatcherInfo.{attribute.name}: must be >= 1, got {value}")


@attrs.frozen
class MatcherInfo:
    """What a matcher declares about itself.

    Attributes:
        name: registry name, e.g. ``"sgm"``.
        description: one line for people.
        max_disparity: largest disparity in pixels the matcher can return, or None if unbounded.
        divisor: input height and width must be multiples of this (the pipeline pads).
        uses_context: the matcher reads the real RGB ``context`` image.
        needs_gpu: the matcher only runs on a GPU.
        fixed_size: ``(H, W)`` when the matcher accepts only inputs of exactly that size
            (e.g. an exported static-shape model); None = any size (a multiple of ``divisor``).
        uses_hints: the matcher reads the hints' virtual disparities: the pipeline then passes
            ``hints=``, an ``(H, W)`` float32 map aligned with ``left`` (pixels, NaN where no
            hint), e.g. to start a refinement from their interpolation.
        adapts_range: the matcher narrows its disparity search per frame: the pipeline then
            passes ``disparity_range=(lo, hi)``, the hints' smallest and largest virtual
            disparity in pixels. Off by default (plugins written before it keep working).
        gives_uncertainty: the matcher also estimates its own per-pixel uncertainty: it then
            implements ``compute_with_uncertainty(left, right, **same keywords as compute)``
            returning ``(disparity, uncertainty)``, both ``(H, W)`` float32, the uncertainty a
            finite ``>= 0`` scale of the disparity's error in pixels (e.g. the scale ``b`` of a
            Laplacian); the pipeline calls it instead of ``compute`` and folds the uncertainty
            into ``Completion.confidence``. Off by default (plugins written before it keep
            working); the conformance kit checks it.
    """

    name: str
    description: str = ""
    max_disparity: float | None = None
    divisor: int = attrs.field(default=1, validator=_positive_int)
    uses_context: bool = False
    needs_gpu: bool = False
    fixed_size: tuple[int, int] | None = attrs.field(
        default=None, converter=lambda v: None if v is None else (int(v[0]), int(v[1]))
    )
    uses_hints: bool = False
    adapts_range: bool = False
    gives_uncertainty: bool = False


@runtime_checkable
class StereoMatcher(Protocol):
    """A stereo matcher: two rectified views in, a left-referenced float disparity out."""

    @property
    def info(self) -> MatcherInfo:
        """The matcher's declared capabilities."""
        ...

    def compute(
        self,
        left: NDArray[np.float32],
        right: NDArray[np.float32],
        *,
        context: NDArray[np.float32] | None = None,
        hints: NDArray[np.float32] | None = None,
    ) -> NDArray[np.float32]:
        """Disparity of ``left`` w.r.t. ``right``.

        Args:
            left: ``(H, W, C)`` float32, 0..255, reference view.
            right: ``(H, W, C)`` float32, 0..255, target view (camera to the right).
            context: optional ``(H, W, 3)`` float32 0..255 real RGB aligned with ``left``
                (given when ``info.uses_context``; ignored otherwise).
            hints: optional ``(H, W)`` float32 virtual disparity of the hints in pixels,
                aligned with ``left``, NaN or 0 where none (given when ``info.uses_hints``;
                ignored otherwise).

        Returns:
            ``(H, W)`` float32 disparity in pixels, >= 0, NaN where there is no estimate.
        """
        ...


@runtime_checkable
class BatchStereoMatcher(StereoMatcher, Protocol):
    """A [`StereoMatcher`][vpp4dc.matching.matcher.StereoMatcher] that also matches several frames of one size at once.

    ``compute_batch(lefts, rights, contexts=..., hints=...)[i]`` must equal
    ``compute(lefts[i], rights[i], context=contexts[i], hints=hints[i])`` (within 0.01 px,
    same NaN positions: the conformance kit checks it). Validate the call with
    [`check_batch`][vpp4dc.matching.matcher.check_batch].
    """

    def compute_batch(
        self,
        lefts: Sequence[NDArray[np.float32]],
        rights: Sequence[NDArray[np.float32]],
        *,
        contexts: Sequence[NDArray[np.float32]] | None = None,
        hints: Sequence[NDArray[np.float32]] | None = None,
    ) -> list[NDArray[np.float32]]:
        """Disparities of ``N`` pairs that all have one shape.

        Args:
            lefts: ``N`` reference views ``(H, W, C)`` float32 0..255, all of one shape.
            rights: ``N`` target views, the shape of ``lefts``.
            contexts: ``N`` RGB images ``(H, W, 3)`` (given when ``info.uses_context``).
            hints: ``N`` hint maps ``(H, W)`` float32 px, NaN where none (given when
                ``info.uses_hints``).

        Returns:
            ``N`` arrays ``(H, W)`` float32, as [`StereoMatcher.compute`][vpp4dc.matching.matcher.StereoMatcher.compute] returns.
        """
        ...


def check_disparity_output(
    disparity: object, shape: tuple[int, int], matcher_name: str, origin: str | None = None
) -> NDArray[np.float32]:
    """Check a matcher's output against the contract; raise [`PluginError`][vpp4dc.errors.PluginError] naming the matcher.

    Args:
        disparity: what ``compute`` returned.
        shape: the expected ``(H, W)``.
        matcher_name: the matcher's name, for the message.
        origin: the distribution that registered it, for the message.

    Returns:
        The same array (float32, ``(H, W)``).
    """
    who = f"matcher {matcher_name!r}" + (f" (from distribution {origin!r})" if origin else "")
    if not isinstance(disparity, np.ndarray):
        raise PluginError(f"{who} returned {type(disparity).__name__}, expected a numpy float32 array")
    if disparity.shape != tuple(shape):
        raise PluginError(f"{who} returned shape {disparity.shape}, expected {tuple(shape)} (H, W)")
    if disparity.dtype != np.float32:
        raise PluginError(f"{who} returned dtype {disparity.dtype}, expected float32")
    finite = np.isfinite(disparity)
    if np.isinf(disparity).any():
        raise PluginError(f"{who} returned inf values; use NaN for 'no estimate'")
    if (disparity[finite] < 0).any():
        raise PluginError(f"{who} returned negative disparities (min {np.nanmin(disparity):g}); the contract is >= 0")
    return disparity


def check_uncertainty_output(
    uncertainty: object, shape: tuple[int, int], matcher_name: str, origin: str | None = None
) -> NDArray[np.float32]:
    """Check the uncertainty a matcher with ``info.gives_uncertainty`` returned: an ``(H, W)``
    float32 array (any float dtype is converted), finite and ``>= 0`` (pixels); raise
    [`PluginError`][vpp4dc.errors.PluginError] naming the matcher otherwise."""
    who = f"matcher {matcher_name!r}" + (f" (from distribution {origin!r})" if origin else "")
    if not isinstance(uncertainty, np.ndarray) or not np.issubdtype(uncertainty.dtype, np.floating):
        raise PluginError(f"{who} declares gives_uncertainty but returned an uncertainty of type "
                          f"{type(uncertainty).__name__} {getattr(uncertainty, 'dtype', '')}, expected a float32 array")
    if uncertainty.shape != tuple(shape):
        raise PluginError(f"{who} returned an uncertainty of shape {uncertainty.shape}, expected {tuple(shape)} (H, W)")
    if not np.isfinite(uncertainty).all() or (uncertainty < 0).any():
        raise PluginError(f"{who} returned an uncertainty that is not finite and >= 0 everywhere "
                          f"({int((~np.isfinite(uncertainty)).sum())} non-finite values)")
    return uncertainty.astype(np.float32, copy=False)


def check_batch(network: str, lefts: Sequence[Any], rights: Sequence[Any],
                contexts: Sequence[Any] | None = None, hints: Sequence[Any] | None = None) -> tuple[int, int]:
    """Validate a matcher's ``compute_batch`` call: as many views (and contexts and hint maps),
    all of one shape, contexts and hint maps of the views' ``(H, W)``; returns ``(H, W)``.
    ``network`` names the matcher in the messages."""
    counts_differ = (contexts is not None and len(contexts) != len(lefts)) or (
        hints is not None and len(hints) != len(lefts))
    if len(lefts) != len(rights) or not lefts or counts_differ:
        raise InputError(f"{network}: compute_batch needs as many left and right (and context and hint) "
                         "images, at least one")
    shape = np.shape(lefts[0])
    for left, right in zip(lefts, rights):
        if np.shape(left) != shape or np.shape(right) != shape:
            raise InputError(f"{network}: left {np.shape(left)} and right {np.shape(right)} differ in shape "
                             f"(every image of a batch must have shape {shape})")
    for context in contexts or ():
        if np.shape(context)[:2] != shape[:2]:
            raise InputError(f"{network}: context {np.shape(context)} does not match left {shape}")
    for hint_map in hints or ():
        if np.shape(hint_map) != shape[:2]:
            raise InputError(f"{network}: hints {np.shape(hint_map)} do not match left {shape} (expected (H, W))")
    return int(shape[0]), int(shape[1])
