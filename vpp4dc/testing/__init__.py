"""Conformance kit for matcher plugins, in the spirit of scikit-learn's ``check_estimator``.

Example:

```python
from vpp4dc.testing import check_matcher
results = check_matcher("sgm", options={"num_disparities": 32})  # MatcherCheckError if a check fails
print([r.status for r in results])                                 # "pass" for every check
```

Every check is a plain function ``check(matcher, *, size, name, options)`` that returns None
or raises `AssertionError` with a message naming the problem; [`CHECKS`][vpp4dc.testing.CHECKS] lists them
in the order [`check_matcher`][vpp4dc.testing.check_matcher] runs them. Plugin authors use it from their tests:

```python
from vpp4dc.testing import parametrize_with_checks

@parametrize_with_checks([MyMatcher(), "sgm"],   # ids mine-odd_sizes, ..., sgm-odd_sizes, ...
                         expected_failed_checks={"mine": {"odd_sizes": "needs sizes divisible by 8"}})
def test_conformance(matcher, check):
    check(matcher)                                # mine-odd_sizes: xfailed, with the reason
```

Conventions shared by the checks (so that each one tests one property):

* Inputs are float32 ``(H, W, 3)`` in 0..255, left = reference, right = target displaced
  to the right (a point at column ``x`` in left is at ``x - d`` in right).
* Except in ``output_contract`` and ``odd_sizes``, the output is read leniently: only its
  shape must be right (else the check fails naming the shape); it is read as float64, and
  NaN, inf and negative values all count as "no estimate". Dtype and sign are
  ``output_contract``'s job.
* Except in ``odd_sizes``, sizes are ``size`` (default ``(64, 96)``) rounded up to a multiple
  of ``lcm(info.divisor, 16)``.
* ``compute`` is called as the pipeline calls it: ``context=`` for matchers with
  ``info.uses_context``, ``hints=`` for those with ``info.uses_hints``; ``signature`` checks
  that every matcher accepts both keywords, and ``batch`` (only for matchers with
  ``compute_batch``, the optional [`BatchStereoMatcher`][vpp4dc.matching.matcher.BatchStereoMatcher]) that
  batching changes nothing.
* Comparisons between two runs that should agree (pickling, re-creation, context, batch) allow
  0.01 px and require the same NaN positions; ``deterministic`` alone asks for bit-identical
  output.

This module imports neither pytest nor hypothesis (they are imported inside the functions
that need them), and ``import vpp4dc`` never imports it.
"""

from __future__ import annotations

import math
import pickle
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.geometry.conversions import disparity_to_depth
from vpp4dc.matching.matcher import BatchStereoMatcher, MatcherInfo

__all__ = [
    "CHECKS",
    "CheckResult",
    "MatcherCheckError",
    "check_matcher",
    "parametrize_with_checks",
    "matcher_labels",
    "expected_failed_for",
    "DEFAULT_SIZE",
]

DEFAULT_SIZE = (64, 96)
PAIR_TOLERANCE = 0.01  # px, for "same behaviour" comparisons between two runs
_STATUSES = ("pass", "fail", "xfail", "skip")


class MatcherCheckError(AssertionError):
    """Raised by [`check_matcher`][vpp4dc.testing.check_matcher] with ``on_fail="raise"``; names the failing check."""


@attrs.frozen
class CheckResult:
    """The outcome of one check.

    [`check_matcher`][vpp4dc.testing.check_matcher] returns one per check, in
    [`CHECKS`][vpp4dc.testing.CHECKS] order; ``vpp4dc test-matcher`` prints them as a table.

    Attributes:
        check: the check's name, a key of [`CHECKS`][vpp4dc.testing.CHECKS] (``"odd_sizes"``,
            ``"info_honest"``, ...): the name to list in ``expected_failures`` /
            ``expected_failed_checks`` and the ``CHECK`` part of the pytest ids
            ``LABEL-CHECK`` of [`parametrize_with_checks`][vpp4dc.testing.parametrize_with_checks].
        status: ``"pass"``, ``"fail"``, ``"xfail"`` (failed, but listed in
            ``expected_failures``) or ``"skip"``.
        message: the failure message, the skip reason, or the expected-failure reason and
            the failure (``"reason; failure"``); ``""`` for a plain pass.
        seconds: wall time of the check.
    """

    check: str
    status: str = attrs.field(validator=attrs.validators.in_(_STATUSES))
    message: str = ""
    seconds: float = 0.0

    @property
    def reason(self) -> str:
        """Alias of `message`."""
        return self.message

    @property
    def ok(self) -> bool:
        """True unless the check failed unexpectedly."""
        return self.status != "fail"


# --------------------------------------------------------------------------- helpers


def _name_of(matcher: Any) -> str:
    try:
        return str(matcher.info.name)
    except Exception:
        return type(matcher).__name__


def _round_up(value: int, divisor: int) -> int:
    return int(math.ceil(value / divisor) * divisor)


def _divisor(matcher: Any) -> int:
    try:
        return max(int(matcher.info.divisor), 1)
    except Exception:
        return 1


def _fixed_size(matcher: Any) -> tuple[int, int] | None:
    info = _info(matcher)
    fixed = None if info is None else info.fixed_size
    return None if fixed is None else (int(fixed[0]), int(fixed[1]))


def _nice_size(matcher: Any, size: tuple[int, int]) -> tuple[int, int]:
    fixed = _fixed_size(matcher)
    if fixed is not None:  # a fixed-size matcher is always checked at its own size
        return fixed
    step = math.lcm(_divisor(matcher), 16)
    return _round_up(int(size[0]), step), _round_up(int(size[1]), step)


def _texture(rng: np.random.Generator, h: int, w: int, channels: int = 3) -> NDArray[np.float32]:
    """Random texture 0..255 with a little spatial correlation (a 2x2 box blur of uniform noise)."""
    t = rng.uniform(0.0, 255.0, size=(h + 1, w + 1, channels))
    t = (t[:-1, :-1] + t[1:, :-1] + t[:-1, 1:] + t[1:, 1:]) / 4.0
    return np.ascontiguousarray(t, dtype=np.float32)


def _shifted_pair(
    rng: np.random.Generator, h: int, w: int, d: int, channels: int = 3
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """A pair with constant integer disparity ``d``: ``right[:, x - d] == left[:, x]``."""
    t = _texture(rng, h, w + d, channels)
    return np.ascontiguousarray(t[:, :w]), np.ascontiguousarray(t[:, d : d + w])


def _compute(matcher: Any, left: NDArray, right: NDArray, context: NDArray | None = None,
             hints: NDArray | None = None) -> NDArray:
    """``compute`` as the pipeline calls it: a matcher with ``info.uses_context`` always gets a
    context (the left view itself when the check has no RGB image), one with
    ``info.uses_hints`` gets ``hints`` (default: a map without any hint, all NaN)."""
    info = _info(matcher)
    if context is None and info is not None and info.uses_context:
        context = np.array(left, dtype=np.float32, copy=True)
    kwargs: dict[str, Any] = {} if context is None else {"context": context}
    if info is not None and info.uses_hints:
        kwargs["hints"] = hints if hints is not None else np.full(np.shape(left)[:2], np.nan, np.float32)
    return matcher.compute(left, right, **kwargs)


def _info(matcher: Any) -> MatcherInfo | None:
    """The matcher's ``info`` when it is a [`MatcherInfo`][vpp4dc.matching.matcher.MatcherInfo] (``info_honest`` reports other types)."""
    try:
        info = matcher.info
    except Exception:
        return None
    return info if isinstance(info, MatcherInfo) else None


def _sparse_truth(disparity: NDArray, seed: int, density: float = 0.05) -> NDArray[np.float32]:
    """A hint map: ``density`` of the pixels (seeded) carry the true disparity, NaN elsewhere."""
    g = np.random.default_rng(seed)
    out = np.full(np.shape(disparity), np.nan, dtype=np.float32)
    pick = g.random(np.shape(disparity)) < density
    out[pick] = np.asarray(disparity, dtype=np.float32)[pick]
    return out


def _lenient(out: Any, shape: tuple[int, int], who: str) -> NDArray[np.float64]:
    """The output as float64 with NaN for every non-estimate; fail only on a wrong shape."""
    arr = np.asarray(out)
    if arr.shape != tuple(shape):
        raise AssertionError(f"{who}: returned shape {arr.shape}, expected {tuple(shape)} (H, W) for inputs of that size")
    arr = arr.astype(np.float64)
    arr[~np.isfinite(arr) | (arr < 0)] = np.nan
    return arr


def _same_behaviour(a: NDArray[np.float64], b: NDArray[np.float64], what: str) -> None:
    na, nb = np.isnan(a), np.isnan(b)
    if not np.array_equal(na, nb):
        raise AssertionError(
            f"{what}: NaN positions differ ({int((na != nb).sum())} of {a.size} pixels)"
        )
    if na.all():
        return
    diff = float(np.max(np.abs(a[~na] - b[~na])))
    if diff > PAIR_TOLERANCE:
        raise AssertionError(f"{what}: outputs differ by up to {diff:.4g} px (tolerance {PAIR_TOLERANCE} px)")


_gpu_cache: dict[str, tuple[bool, str]] = {}


def _gpu_status() -> tuple[bool, str]:
    """(available, reason when not) for CUDA through torch, imported lazily and cached."""
    if "cuda" not in _gpu_cache:
        try:
            import torch  # noqa: PLC0415 - only for matchers that declare needs_gpu
        except Exception as exc:  # not installed or broken
            _gpu_cache["cuda"] = (False, f"torch cannot be imported ({type(exc).__name__}: {exc})")
        else:
            ok = bool(torch.cuda.is_available())
            _gpu_cache["cuda"] = (ok, "" if ok else "torch.cuda.is_available() is False")
    return _gpu_cache["cuda"]


def can_compute(matcher: Any) -> tuple[bool, str]:
    """Whether the matcher can run here; the reason when it cannot (needs_gpu without CUDA)."""
    try:
        needs = bool(matcher.info.needs_gpu)
    except Exception:
        return True, ""
    if not needs:
        return True, ""
    ok, why = _gpu_status()
    return ok, ("" if ok else f"matcher declares needs_gpu=True and {why}")


# --------------------------------------------------------------------------- checks


def check_output_contract(matcher: Any, *, size: tuple[int, int] = DEFAULT_SIZE, **_: Any) -> None:
    """The output is a numpy float32 ``(H, W)`` array, no inf, no negative values (NaN allowed).

    Run on a random-texture pair with disparity 6 px, once with 3-channel and once with
    1-channel inputs (the contract allows ``C`` of 1 or 3), at ``size`` rounded up to
    ``lcm(info.divisor, 16)``.
    """
    h, w = _nice_size(matcher, size)
    for channels in (3, 1):
        left, right = _shifted_pair(np.random.default_rng(1), h, w, 6, channels)
        out = _compute(matcher, left, right)
        where = f"with {channels}-channel inputs of shape {left.shape}"
        if not isinstance(out, np.ndarray):
            raise AssertionError(f"output_contract: returned {type(out).__name__} {where}, expected a numpy array")
        if out.dtype != np.float32:
            raise AssertionError(f"output_contract: returned dtype {out.dtype} {where}, expected float32")
        if out.shape != (h, w):
            raise AssertionError(f"output_contract: returned shape {out.shape} {where}, expected {(h, w)} (H, W)")
        if np.isinf(out).any():
            raise AssertionError(
                f"output_contract: returned {int(np.isinf(out).sum())} inf values {where}; use NaN for 'no estimate'"
            )
        neg = np.isfinite(out) & (out < 0)
        if neg.any():
            raise AssertionError(
                f"output_contract: returned {int(neg.sum())} negative values (min {float(out[neg].min()):g}) {where}; "
                "disparities must be >= 0, NaN for 'no estimate'"
            )


def check_inputs_not_modified(matcher: Any, *, size: tuple[int, int] = DEFAULT_SIZE, **_: Any) -> None:
    """``compute`` never writes to ``left``, ``right`` or ``context``.

    Twice: first with read-only arrays (``writeable=False``; an attempt to write raises
    ``ValueError`` inside the matcher, reported here), then with writeable arrays whose
    bytes are compared with copies taken before the call.
    """
    h, w = _nice_size(matcher, size)
    left, right = _shifted_pair(np.random.default_rng(2), h, w, 6)
    context = _texture(np.random.default_rng(3), h, w)
    ro = [a.copy() for a in (left, right, context)]
    for a in ro:
        a.setflags(write=False)
    try:
        _compute(matcher, ro[0], ro[1], ro[2])
    except ValueError as exc:
        if "read-only" in str(exc) or "not writeable" in str(exc) or "readonly" in str(exc):
            raise AssertionError(
                f"inputs_not_modified: compute tried to write to a read-only input ({exc})"
            ) from exc
        raise
    rw = [a.copy() for a in (left, right, context)]
    _compute(matcher, rw[0], rw[1], rw[2])
    for label, before, after in zip(("left", "right", "context"), (left, right, context), rw):
        if before.tobytes() != after.tobytes():
            changed = int(np.count_nonzero(before != after))
            raise AssertionError(f"inputs_not_modified: compute modified its {label!r} input ({changed} values changed)")


def _odd_shapes(matcher: Any, size: tuple[int, int]) -> list[tuple[int, int]]:
    div = _divisor(matcher)
    h, w = int(size[0]), int(size[1])
    raw = [(h | 1, w | 1), (h // 2 + 1 | 1, w - 1 | 1), (37, 53)]
    shapes = []
    for a, b in raw:
        s = (_round_up(a, div), _round_up(b, div))
        if s not in shapes:
            shapes.append(s)
    return shapes


def check_odd_sizes(matcher: Any, *, size: tuple[int, int] = DEFAULT_SIZE, **_: Any) -> None:
    """Inputs of unusual sizes give an output of exactly that ``(H, W)``, without crashing.

    Precisely: the shapes ``(H|1, W|1)``, ``((H//2+1)|1, (W-1)|1)`` and ``(37, 53)`` (``H, W``
    = ``size``; ``|1`` makes the number odd), each rounded up to a multiple of
    ``info.divisor`` -- the sizes the pipeline hands over after padding. With
    ``divisor == 1`` (or any odd divisor) they stay odd, so a matcher that declares
    ``divisor=1`` but silently crops or rounds to a multiple of 2, 8, 16... fails here;
    sizes that are *not* multiples of ``divisor`` are never passed, as the contract lets the
    matcher refuse them. Only the output's type and shape are checked.
    """
    for h, w in _odd_shapes(matcher, size):
        left, right = _shifted_pair(np.random.default_rng(4), h, w, 4)
        try:
            out = _compute(matcher, left, right)
        except Exception as exc:
            raise AssertionError(
                f"odd_sizes: compute raised on inputs of shape {left.shape} "
                f"(info.divisor={_divisor(matcher)}): {type(exc).__name__}: {exc}"
            ) from exc
        shape = getattr(out, "shape", None)
        if not isinstance(out, np.ndarray) or shape != (h, w):
            raise AssertionError(
                f"odd_sizes: returned shape {shape} for inputs of shape {left.shape}, expected {(h, w)} (H, W); "
                f"info.divisor={_divisor(matcher)} declares that this size must work"
            )


SHIFT = 6


def check_constant_shift(matcher: Any, *, size: tuple[int, int] = DEFAULT_SIZE, **_: Any) -> None:
    """A random-texture pair shifted by 6 px is recovered.

    Tolerance: in the interior (8 px from the top, bottom and right borders, and
    ``6 + 8`` px from the left border, where the target has no match), at least 50 % of the
    pixels have an estimate and the median absolute error of those estimates is < 1 px.
    """
    h, w = _nice_size(matcher, size)
    left, right = _shifted_pair(np.random.default_rng(5), h, w, SHIFT)
    truth = np.full((h, w), float(SHIFT))
    out = _lenient(_compute(matcher, left, right, hints=_sparse_truth(truth, 5)), (h, w), "constant_shift")
    m = 8
    inner = out[m : h - m, SHIFT + m : w - m]
    valid = np.isfinite(inner)
    frac = float(valid.mean()) if inner.size else 0.0
    if frac < 0.5:
        raise AssertionError(
            f"constant_shift: only {frac:.0%} of the interior has an estimate (need >= 50 %) for a {SHIFT} px shift"
        )
    err = float(np.median(np.abs(inner[valid] - SHIFT)))
    if err >= 1.0:
        raise AssertionError(
            f"constant_shift: median abs error {err:.3g} px in the interior for a {SHIFT} px shift (need < 1 px; "
            f"median estimate {float(np.median(inner[valid])):.3g} px)"
        )


def virtual_plane_scene(
    shape: tuple[int, int], seed: int = 0, density: float = 0.05, d_range: tuple[float, float] = (4.0, 20.0)
) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
    """A random planar scene: ``(sparse_depth, disparity)`` for a rig with ``bf = 100`` px·m.

    The plane's disparity ``a + b x + c y`` spans a random sub-range of ``d_range`` over the
    image; ``density`` of the pixels (seeded) carry a hint.
    """
    h, w = shape
    g = np.random.default_rng(seed)
    lo, hi = sorted(g.uniform(*d_range, size=2))
    corners = g.uniform(lo, hi, size=3)  # disparity at (0,0), (0,w-1), (h-1,0)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    disp = corners[0] + (corners[1] - corners[0]) * xs / max(w - 1, 1) + (corners[2] - corners[0]) * ys / max(h - 1, 1)
    disp = np.clip(disp, d_range[0], d_range[1])
    mask = g.random((h, w)) < density
    depth = np.zeros((h, w), dtype=np.float32)
    depth[mask] = disparity_to_depth(disp[mask], focal=100.0, baseline=1.0)
    return depth, disp


def check_virtual_pattern_plane(matcher: Any, *, size: tuple[int, int] = DEFAULT_SIZE, **_: Any) -> None:
    """A virtual-pattern pair of a random plane, made by the core projector, is recovered.

    Scene: a plane with disparity in 4..20 px (seeded), hints at 5 % of the pixels, the
    default [`RandomPattern`][vpp4dc.projection.pattern.RandomPattern] painted by the core projector through
    [`vpp4dc.completion.pipeline.Pipeline.project`][vpp4dc.completion.pipeline.Pipeline.project] (seed 0). The pair is padded further on the left and
    bottom with the fill colour to a multiple of ``lcm(info.divisor, 16)`` (shape handling is
    ``odd_sizes``' job). Tolerance: on the pixels painted in the left view, at least 50 % have
    an estimate and the median absolute error of those is < 1 px.
    """
    from vpp4dc.geometry.camera import Intrinsics
    from vpp4dc.projection.pattern import RandomPattern
    from vpp4dc.completion.pipeline import Pipeline
    from vpp4dc.geometry.rig import VirtualRig

    h, w = _nice_size(matcher, size)
    fixed = _fixed_size(matcher)
    if fixed is not None:  # leave room for the projector's left padding (disparities <= 20 px)
        w = max(w - 32, 16)
    depth, disp = virtual_plane_scene((h, w), seed=11)
    rig = VirtualRig(Intrinsics.from_focal(100.0, w, h), baseline=1.0)  # bf = 100
    pair = Pipeline(rig=rig, matcher=matcher, pattern=RandomPattern(), seed=0).project(None, depth)
    hp, wp = pair.padded_shape
    step = math.lcm(_divisor(matcher), 16)
    extra_left, extra_bottom = _round_up(wp, step) - wp, _round_up(hp, step) - hp
    if fixed is not None:
        extra_left, extra_bottom = fixed[1] - wp, fixed[0] - hp
    widths = ((0, extra_bottom), (extra_left, 0), (0, 0))
    left = np.pad(pair.left, widths, constant_values=0.0)  # the projector's default fill
    right = np.pad(pair.right, widths, constant_values=0.0)
    from vpp4dc.completion.pipeline import hint_map

    hints_pad = np.pad(hint_map(pair, Pipeline(rig=rig, matcher=matcher).hints_from_depth(depth)),
                       ((0, extra_bottom), (extra_left, 0)), constant_values=np.nan)
    out = _lenient(_compute(matcher, left, right, hints=hints_pad), left.shape[:2], "virtual_pattern_plane")
    out = pair.crop(out[:hp, extra_left:])
    painted = pair.crop(pair.left_mask)
    est = out[painted]
    valid = np.isfinite(est)
    frac = float(valid.mean()) if est.size else 0.0
    if frac < 0.5:
        raise AssertionError(
            f"virtual_pattern_plane: only {frac:.0%} of the {est.size} painted pixels have an estimate (need >= 50 %)"
        )
    err = float(np.median(np.abs(est[valid] - disp[painted][valid])))
    if err >= 1.0:
        raise AssertionError(
            f"virtual_pattern_plane: median abs error {err:.3g} px on painted pixels (need < 1 px; "
            f"true disparity {disp.min():.1f}..{disp.max():.1f} px)"
        )


def check_deterministic(matcher: Any, *, size: tuple[int, int] = DEFAULT_SIZE, **_: Any) -> None:
    """The same input twice gives bit-identical output, NaN positions included."""
    h, w = _nice_size(matcher, size)
    left, right = _shifted_pair(np.random.default_rng(6), h, w, 5)
    a = np.asarray(_compute(matcher, left.copy(), right.copy()))
    b = np.asarray(_compute(matcher, left.copy(), right.copy()))
    if a.shape != b.shape:
        raise AssertionError(f"deterministic: two runs returned shapes {a.shape} and {b.shape}")
    na, nb = np.isnan(a), np.isnan(b)
    if not np.array_equal(na, nb):
        raise AssertionError(f"deterministic: NaN positions differ between two runs ({int((na != nb).sum())} pixels)")
    if not np.array_equal(a[~na], b[~nb]):
        diff = float(np.max(np.abs(a[~na].astype(np.float64) - b[~nb].astype(np.float64))))
        raise AssertionError(f"deterministic: two runs on the same input differ by up to {diff:.3g} px")


def _small_pair(matcher: Any, size: tuple[int, int]) -> tuple[NDArray[np.float32], NDArray[np.float32], tuple[int, int]]:
    h, w = _nice_size(matcher, (min(size[0], 32), min(size[1], 64)))
    left, right = _shifted_pair(np.random.default_rng(7), h, w, 5)
    return left, right, (h, w)


def check_picklable(matcher: Any, *, size: tuple[int, int] = DEFAULT_SIZE, **_: Any) -> None:
    """``pickle`` round trip gives a matcher with an equal ``info`` and the same output on a small pair.

    "Same output": same NaN positions and values within 0.01 px. If the matcher needs a GPU
    and none is available, only the round trip and ``info`` are checked.
    """
    try:
        clone = pickle.loads(pickle.dumps(matcher))
    except Exception as exc:
        raise AssertionError(f"picklable: pickle round trip failed: {type(exc).__name__}: {exc}") from exc
    if clone.info != matcher.info:
        raise AssertionError(f"picklable: info changed in the round trip: {matcher.info!r} -> {clone.info!r}")
    if not can_compute(matcher)[0]:
        return
    left, right, shape = _small_pair(matcher, size)
    a = _lenient(_compute(matcher, left, right), shape, "picklable")
    b = _lenient(_compute(clone, left, right), shape, "picklable (unpickled copy)")
    _same_behaviour(a, b, "picklable: the unpickled matcher behaves differently")


def check_recreatable_from_name(
    matcher: Any, *, size: tuple[int, int] = DEFAULT_SIZE, name: str | None = None, options: Mapping[str, Any] | None = None, **_: Any
) -> None:
    """``create_matcher(name, **options)`` again gives a matcher with equal ``info`` and output.

    Only meaningful when the kit was given a registry name; [`check_matcher`][vpp4dc.testing.check_matcher] skips it
    otherwise. "Same output" as in ``picklable``.
    """
    if name is None:
        raise AssertionError("recreatable_from_name: no registry name given (check_matcher skips this check then)")
    from vpp4dc.matching.registry import create_matcher

    try:
        again = create_matcher(name, **dict(options or {}))
    except Exception as exc:
        raise AssertionError(
            f"recreatable_from_name: create_matcher({name!r}, **{dict(options or {})!r}) raised {type(exc).__name__}: {exc}"
        ) from exc
    if again.info != matcher.info:
        raise AssertionError(f"recreatable_from_name: info differs: {matcher.info!r} vs {again.info!r}")
    if not can_compute(matcher)[0]:
        return
    left, right, shape = _small_pair(matcher, size)
    a = _lenient(_compute(matcher, left, right), shape, "recreatable_from_name")
    b = _lenient(_compute(again, left, right), shape, "recreatable_from_name (re-created)")
    _same_behaviour(a, b, f"recreatable_from_name: a second create_matcher({name!r}) behaves differently")


def check_info_honest(matcher: Any, *, size: tuple[int, int] = DEFAULT_SIZE, **_: Any) -> None:
    """``info`` is a [`MatcherInfo`][vpp4dc.matching.matcher.MatcherInfo] and the matcher behaves as it declares.

    * ``max_disparity`` (when not None): no finite output exceeds it by more than 0.5 px, on
      a 6 px shifted pair and on a pair of two unrelated random images (which invites
      arbitrary disparities).
    * ``uses_context`` False: passing a random ``context`` changes nothing (same NaN positions,
      values within 0.01 px of the run without context).
    * ``gives_uncertainty`` True: ``compute_with_uncertainty`` returns the disparity of
      ``compute`` and an ``(H, W)`` finite, non-negative uncertainty (`check_uncertainty`).

    If the matcher needs a GPU and none is available, only the type of ``info`` is checked.
    """
    info = matcher.info
    if not isinstance(info, MatcherInfo):
        raise AssertionError(f"info_honest: info is {type(info).__name__}, expected vpp4dc.matching.matcher.MatcherInfo")
    if not can_compute(matcher)[0]:
        return
    h, w = _nice_size(matcher, size)
    g = np.random.default_rng(8)
    left, right = _shifted_pair(g, h, w, SHIFT)
    base = _lenient(_compute(matcher, left, right), (h, w), "info_honest")
    if info.max_disparity is not None:
        noise = _lenient(_compute(matcher, _texture(g, h, w), _texture(g, h, w)), (h, w), "info_honest")
        for label, out in (("a 6 px shifted pair", base), ("two unrelated random images", noise)):
            if np.isfinite(out).any() and float(np.nanmax(out)) > info.max_disparity + 0.5:
                raise AssertionError(
                    f"info_honest: output {float(np.nanmax(out)):.3g} px on {label} exceeds "
                    f"info.max_disparity={info.max_disparity:g} (+0.5 px slack)"
                )
    if not info.uses_context:
        context = _texture(g, h, w)
        with_ctx = _lenient(_compute(matcher, left, right, context), (h, w), "info_honest")
        _same_behaviour(
            base, with_ctx, "info_honest: info.uses_context is False but passing a context changes the output"
        )
    if info.gives_uncertainty:
        check_uncertainty(matcher, size=size)


def check_signature(matcher: Any, **_: Any) -> None:
    """``compute`` accepts ``left, right`` and the keywords ``context=`` and ``hints=`` (the
    [`StereoMatcher`][vpp4dc.matching.matcher.StereoMatcher] protocol), and ``compute_batch``, when the
    matcher has one, accepts ``lefts, rights`` and ``contexts=`` and ``hints=``.

    Read from `inspect.signature` (a ``**kwargs`` parameter accepts every keyword);
    a callable without a readable signature passes.
    """
    import inspect

    for method, names in (("compute", ("context", "hints")), ("compute_batch", ("contexts", "hints"))):
        fn = getattr(matcher, method, None)
        if fn is None and method == "compute_batch":
            continue
        if not callable(fn):
            raise AssertionError(f"signature: the matcher has no callable {method}")
        try:
            params = inspect.signature(fn).parameters
        except (TypeError, ValueError):  # a builtin or extension without a signature
            continue
        kinds = {p.kind for p in params.values()}
        if inspect.Parameter.VAR_KEYWORD in kinds:
            continue
        keywords = {n for n, p in params.items()
                    if p.kind in (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)}
        missing = [n for n in names if n not in keywords]
        if missing:
            raise AssertionError(
                f"signature: {method}{inspect.signature(fn)} does not accept the keyword(s) "
                f"{', '.join(m + '=' for m in missing)}; the protocol is "
                + ("compute(left, right, *, context=None, hints=None)" if method == "compute"
                   else "compute_batch(lefts, rights, *, contexts=None, hints=None)")
            )


def check_batch_matches_single(matcher: Any, *, size: tuple[int, int] = DEFAULT_SIZE, **_: Any) -> None:
    """``compute_batch`` on three pairs of one size equals ``compute`` on each (skipped for
    matchers without ``compute_batch``).

    The pairs are random textures shifted by 4, 6 and 8 px at the ``_small_pair`` size; a
    matcher with ``info.uses_context`` gets the left views as contexts, one with
    ``info.uses_hints`` gets 5 % of the true disparity. It must return a list of three maps
    of the inputs' ``(H, W)``, each matching the single-frame output as in ``picklable``
    (same NaN positions, values within 0.01 px).
    """
    if not isinstance(matcher, BatchStereoMatcher):
        raise AssertionError("batch: the matcher has no compute_batch (check_matcher skips this check then)")
    h, w = _nice_size(matcher, (min(size[0], 32), min(size[1], 64)))
    info = _info(matcher)
    pairs = [_shifted_pair(np.random.default_rng(20 + d), h, w, d) for d in (4, 6, 8)]
    maps = [_sparse_truth(np.full((h, w), float(d)), d) for d in (4, 6, 8)]
    options: dict[str, Any] = {}
    if info is not None and info.uses_context:
        options["contexts"] = [np.array(left, copy=True) for left, _ in pairs]
    if info is not None and info.uses_hints:
        options["hints"] = maps
    outs = list(matcher.compute_batch([p[0] for p in pairs], [p[1] for p in pairs], **options))
    if len(outs) != len(pairs):
        raise AssertionError(f"batch: compute_batch returned {len(outs)} maps for {len(pairs)} pairs")
    for i, ((left, right), hint_map, out) in enumerate(zip(pairs, maps, outs)):
        single = _lenient(_compute(matcher, left, right, hints=hint_map), (h, w), "batch (compute)")
        batched = _lenient(out, (h, w), f"batch (compute_batch, frame {i})")
        _same_behaviour(single, batched, f"batch: frame {i} of compute_batch differs from compute")


def check_uncertainty(matcher: Any, *, size: tuple[int, int] = DEFAULT_SIZE, **_: Any) -> None:
    """A matcher declaring ``info.gives_uncertainty`` has ``compute_with_uncertainty`` returning
    ``(disparity, uncertainty)``: the disparity as ``compute`` gives it (same NaN positions,
    within 0.01 px), the uncertainty an ``(H, W)`` float array, finite and >= 0 (pixels)
    everywhere; part of ``info_honest`` for a matcher that declares ``gives_uncertainty``."""
    info = _info(matcher)
    if info is None or not info.gives_uncertainty:
        raise AssertionError("uncertainty: the matcher does not declare gives_uncertainty")
    method = getattr(matcher, "compute_with_uncertainty", None)
    if not callable(method):
        raise AssertionError("uncertainty: info.gives_uncertainty is True but the matcher has no "
                             "compute_with_uncertainty(left, right, **kwargs) method")
    left, right, (h, w) = _small_pair(matcher, size)
    kwargs: dict[str, Any] = {"context": np.array(left, copy=True)} if info.uses_context else {}
    if info.uses_hints:
        kwargs["hints"] = np.full((h, w), np.nan, np.float32)
    out = method(left, right, **kwargs)
    if not isinstance(out, tuple) or len(out) != 2:
        raise AssertionError(f"uncertainty: compute_with_uncertainty returned {type(out).__name__}, expected a "
                             "(disparity, uncertainty) tuple")
    disparity, uncertainty = out
    _same_behaviour(_lenient(_compute(matcher, left, right), (h, w), "uncertainty (compute)"),
                    _lenient(disparity, (h, w), "uncertainty (compute_with_uncertainty)"),
                    "uncertainty: the disparity of compute_with_uncertainty differs from compute")
    u = np.asarray(uncertainty)
    if u.shape != (h, w) or not np.issubdtype(u.dtype, np.floating):
        raise AssertionError(f"uncertainty: expected an ({h}, {w}) float array, got {u.dtype} {u.shape}")
    if not np.isfinite(u).all() or (u < 0).any():
        raise AssertionError(f"uncertainty: must be finite and >= 0 everywhere ({int((~np.isfinite(u)).sum())} "
                             f"non-finite, min {np.nanmin(u) if np.isfinite(u).any() else float('nan'):g})")


Check = Callable[..., None]

CHECKS: dict[str, Check] = {
    "signature": check_signature,
    "output_contract": check_output_contract,
    "inputs_not_modified": check_inputs_not_modified,
    "odd_sizes": check_odd_sizes,
    "constant_shift": check_constant_shift,
    "virtual_pattern_plane": check_virtual_pattern_plane,
    "deterministic": check_deterministic,
    "picklable": check_picklable,
    "recreatable_from_name": check_recreatable_from_name,
    "info_honest": check_info_honest,
    "batch": check_batch_matches_single,
}
"""The checks, by name, in the order [`check_matcher`][vpp4dc.testing.check_matcher] runs them."""

#: The checks that run the matcher (skipped where it cannot compute, e.g. needs_gpu without CUDA);
#: picklable and info_honest check what they can without running it.
HEAVY_CHECKS = {"output_contract", "inputs_not_modified", "odd_sizes", "constant_shift", "virtual_pattern_plane",
                "deterministic", "batch"}


def skip_reason(check_name: str, matcher: Any, name: str | None) -> str | None:
    """Why ``check_name`` does not apply to ``matcher`` (None when it runs)."""
    if check_name == "recreatable_from_name" and name is None:
        return "matcher given as an object, not by registry name"
    if check_name == "batch" and not isinstance(matcher, BatchStereoMatcher):
        return "the matcher has no compute_batch (BatchStereoMatcher is optional)"
    if check_name in HEAVY_CHECKS:
        ok, why = can_compute(matcher)
        if not ok:
            return why
    if check_name == "odd_sizes" and _fixed_size(matcher) is not None:
        return f"matcher declares fixed_size={_fixed_size(matcher)}"
    return None


# --------------------------------------------------------------------------- runner


def resolve_matcher(matcher_or_name: Any, options: Mapping[str, Any] | None) -> tuple[Any, str | None]:
    """``(matcher, registered name or None)``: a name is built with ``options`` through the registry."""
    if isinstance(matcher_or_name, str):
        from vpp4dc.matching.registry import create_matcher

        return create_matcher(matcher_or_name, **dict(options or {})), matcher_or_name
    if options:
        raise TypeError("check_matcher: options= is only for a matcher given by name")
    return matcher_or_name, None


def _run_one(
    check_name: str,
    matcher: Any,
    *,
    name: str | None,
    options: Mapping[str, Any] | None,
    size: tuple[int, int],
    expected_failures: Mapping[str, str],
) -> CheckResult:
    t0 = time.perf_counter()
    skip = skip_reason(check_name, matcher, name)
    if skip is not None:
        return CheckResult(check_name, "skip", skip, 0.0)
    try:
        CHECKS[check_name](matcher, size=size, name=name, options=options)
    except Exception as exc:
        msg = str(exc) if isinstance(exc, AssertionError) else f"{check_name}: raised {type(exc).__name__}: {exc}"
        dt = time.perf_counter() - t0
        if check_name in expected_failures:
            return CheckResult(check_name, "xfail", f"{expected_failures[check_name]}; {msg}", dt)
        return CheckResult(check_name, "fail", msg, dt)
    dt = time.perf_counter() - t0
    if check_name in expected_failures:
        # an expected failure that passes is reported as a pass, with a note
        return CheckResult(check_name, "pass", f"listed in expected_failures ({expected_failures[check_name]}) but passed", dt)
    return CheckResult(check_name, "pass", "", dt)


def check_matcher(
    matcher_or_name: Any,
    *,
    options: Mapping[str, Any] | None = None,
    expected_failures: Mapping[str, str] | None = None,
    on_fail: str = "raise",
    size: tuple[int, int] = DEFAULT_SIZE,
    checks: Iterable[str] | None = None,
) -> list[CheckResult]:
    """Run every check of [`CHECKS`][vpp4dc.testing.CHECKS] on a matcher.

    Args:
        matcher_or_name: a matcher object, or a registry name (then built with
            ``create_matcher(name, **options)`` and ``recreatable_from_name`` runs).
        options: the matcher's options, with a name only.
        expected_failures: ``{check name: reason}``; those checks' failures become ``"xfail"``.
        on_fail: ``"raise"`` (after all checks ran, raise [`MatcherCheckError`][vpp4dc.testing.MatcherCheckError], an
            ``AssertionError``, naming every failed check), ``"warn"`` (a ``UserWarning`` per
            failure) or ``"return"`` (just return the results).
        size: ``(H, W)`` of the test images (rounded up as each check says).
        checks: a subset of check names to run (default: all, in order).

    Returns:
        One [`CheckResult`][vpp4dc.testing.CheckResult] per check, in [`CHECKS`][vpp4dc.testing.CHECKS] order.
    """
    if on_fail not in ("raise", "warn", "return"):
        raise ValueError(f"on_fail: must be 'raise', 'warn' or 'return', got {on_fail!r}")
    expected = dict(expected_failures or {})
    unknown = sorted(set(expected) - set(CHECKS))
    if unknown:
        raise ValueError(f"expected_failures: unknown checks {unknown}; known: {list(CHECKS)}")
    selected = list(CHECKS) if checks is None else [c for c in CHECKS if c in set(checks)]
    if checks is not None:
        bad = sorted(set(checks) - set(CHECKS))
        if bad:
            raise ValueError(f"checks: unknown checks {bad}; known: {list(CHECKS)}")
    matcher, name = resolve_matcher(matcher_or_name, options)
    results = [
        _run_one(c, matcher, name=name, options=options, size=(int(size[0]), int(size[1])),
                 expected_failures=expected)
        for c in selected
    ]
    failed = [r for r in results if r.status == "fail"]
    if failed:
        who = _name_of(matcher)
        if on_fail == "raise":
            lines = "\n".join(f"  {r.message}" for r in failed)
            raise MatcherCheckError(f"matcher {who!r} failed {len(failed)} check(s): {', '.join(r.check for r in failed)}\n{lines}")
        if on_fail == "warn":
            for r in failed:
                warnings.warn(f"matcher {who!r} failed check {r.check}: {r.message}", UserWarning, stacklevel=2)
    return results


def format_results(results: Iterable[CheckResult]) -> str:
    """A plain-text table: check, status, time, message."""
    rows = [("check", "status", "time", "message")] + [
        (r.check, r.status, f"{r.seconds:.2f}s", r.message.replace("\n", " ")) for r in results
    ]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    w2 = max(len(r[2]) for r in rows)
    return "\n".join(f"{a:<{w0}}  {b:<{w1}}  {c:>{w2}}  {d}".rstrip() for a, b, c, d in rows)


def matcher_labels(matchers: Sequence[Any]) -> list[str]:
    """The pytest id prefix of each entry of [`parametrize_with_checks`][vpp4dc.testing.parametrize_with_checks]'s ``matchers``.

    A registry name is its own label (``"mine"``: ids ``mine-odd_sizes``); an object is labelled
    by its ``info.name`` (its class name without a readable ``info``). An object whose label is
    already taken -- by a name in the list (``["sad", SadMatcher()]``) or by an earlier object --
    gets ``NAME_object``, then ``NAME_object2``, ``NAME_object3``... so that no two entries share
    an id (pytest would otherwise append ``0``/``1``). The same name listed twice is a
    ``ValueError`` (one name builds one matcher).
    """
    names = [m for m in matchers if isinstance(m, str)]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"parametrize_with_checks: matcher name(s) {twice} listed twice; list each name once "
                         "(options are given per name)")
    taken = set(names)
    labels: list[str] = []
    for m in matchers:
        if isinstance(m, str):
            labels.append(m)
            continue
        base = _name_of(m)
        label, n = base, 1
        while label in taken:
            n += 1
            label = f"{base}_object" if n == 2 else f"{base}_object{n - 1}"
        taken.add(label)
        labels.append(label)
    return labels


ExpectedFailed = Mapping[str, Mapping[str, str]] | Mapping[str, str] | Callable[[Any], Mapping[str, str] | None]


def _known_checks(expected: object, who: str) -> dict[str, str]:
    if not isinstance(expected, Mapping):
        raise TypeError(f"expected_failed_checks for {who}: expected a dict {{check name: reason}}, "
                        f"got {type(expected).__name__}")
    unknown = sorted(set(expected) - set(CHECKS))
    if unknown:
        raise ValueError(f"expected_failed_checks for {who}: unknown check(s) {unknown}; known: {list(CHECKS)}")
    return {str(k): str(v) for k, v in expected.items()}


def expected_failed_for(
    expected_failed_checks: ExpectedFailed | None, matcher: Any, label: str, labels: Sequence[str]
) -> dict[str, str]:
    """``{check name: reason}`` of one matcher, from any form ``expected_failed_checks`` takes:

    * a callable ``f(matcher) -> {check: reason}`` (or None), as scikit-learn's;
    * a dict ``{label: {check: reason}}``, keyed by the labels of
      [`matcher_labels`][vpp4dc.testing.matcher_labels] (a label not in ``labels`` is a ``ValueError``);
    * a flat dict ``{check: reason}`` (every value a string): the same for every matcher.

    Unknown check names are a ``ValueError`` listing the known ones.
    """
    if expected_failed_checks is None:
        return {}
    if callable(expected_failed_checks):
        return _known_checks(expected_failed_checks(matcher) or {}, repr(label))
    if not isinstance(expected_failed_checks, Mapping):
        raise TypeError("expected_failed_checks: expected a callable matcher -> {check: reason}, a dict "
                        f"{{matcher label: {{check: reason}}}} or {{check: reason}}, got {type(expected_failed_checks).__name__}")
    if expected_failed_checks and all(isinstance(v, str) for v in expected_failed_checks.values()):
        as_labels = sorted(set(expected_failed_checks) & set(labels) - set(CHECKS))
        if as_labels:
            raise ValueError(f"expected_failed_checks: {as_labels} are matcher labels, not checks: give "
                             "{label: {check name: reason}} (or {check name: reason} for every matcher)")
        return _known_checks(expected_failed_checks, "every matcher")
    stray = sorted(set(expected_failed_checks) - set(labels))
    if stray:
        raise ValueError(f"expected_failed_checks: no matcher labelled {stray} in the list; the labels are "
                         f"{list(labels)} (registry names, or info.name for objects)")
    return _known_checks(expected_failed_checks.get(label, {}), repr(label))


def parametrize_with_checks(
    matchers: Iterable[Any],
    *,
    options: Mapping[str, Mapping[str, Any]] | None = None,
    expected_failed_checks: ExpectedFailed | None = None,
) -> Any:
    """A ``pytest.mark.parametrize`` over ``(matcher, check)``: one test id per pair.

    ``matchers`` holds objects or registry names (names are built with
    ``create_matcher(name, **options.get(name, {}))`` at collection time). The test receives
    ``matcher`` (the object) and ``check``, a callable ``check(matcher)`` that runs one check
    (raising ``AssertionError`` on failure; ``recreatable_from_name`` is bound to the name,
    and for objects it calls ``pytest.skip``; checks of a matcher that needs an absent GPU skip
    too).

    Ids are ``LABEL-CHECK``, e.g. ``mine-odd_sizes``; LABEL is the registry name, or an
    object's ``info.name`` (``NAME_object`` where that name is taken: see
    [`matcher_labels`][vpp4dc.testing.matcher_labels]), so ids never repeat.

    Args:
        matchers: matcher objects and registry names.
        options: ``{name: {option: value}}`` for the names.
        expected_failed_checks: the checks expected to fail, as scikit-learn's
            ``parametrize_with_checks(..., expected_failed_checks=...)``: a callable
            ``f(matcher) -> {check name: reason}``, a dict ``{label: {check name: reason}}`` or,
            for every matcher, ``{check name: reason}``
            ([`expected_failed_for`][vpp4dc.testing.expected_failed_for]). Those tests are marked
            ``pytest.mark.xfail(reason=reason)``: a failure reports ``xfailed`` with the reason, a pass
            ``xpassed``.
    """
    import pytest

    if isinstance(matchers, (str, bytes)) or not isinstance(matchers, Iterable):
        raise TypeError(f"parametrize_with_checks: matchers must be a list of matchers and registry names, got "
                        f"{type(matchers).__name__} {matchers!r:.60} (a single name: [{matchers!r:.40}])")
    opts = dict(options or {})
    entries = list(matchers)
    labels = matcher_labels(entries)
    params = []
    for m, label in zip(entries, labels):
        name = m if isinstance(m, str) else None
        mopts = dict(opts.get(name, {})) if name else {}
        obj, _ = resolve_matcher(m, mopts if name else None)
        expected = expected_failed_for(expected_failed_checks, obj, label, labels)
        for check_name in CHECKS:
            marks = [pytest.mark.xfail(reason=expected[check_name], strict=False)] if check_name in expected else []
            params.append(pytest.param(obj, bound_check(check_name, name, mopts), id=f"{label}-{check_name}",
                                       marks=marks))
    return pytest.mark.parametrize(("matcher", "check"), params)


def bound_check(check_name: str, name: str | None, options: Mapping[str, Any]) -> Callable[[Any], None]:
    """``check(matcher)`` running check ``check_name`` as [`parametrize_with_checks`][vpp4dc.testing.parametrize_with_checks]
    hands it to a test: bound to the registry ``name`` and ``options``; ``pytest.skip`` with the
    reason where the check does not apply ([`skip_reason`][vpp4dc.testing.skip_reason])."""
    import functools

    def run(matcher: Any) -> None:
        skip = skip_reason(check_name, matcher, name)
        if skip is not None:
            import pytest

            pytest.skip(skip)
        CHECKS[check_name](matcher, name=name, options=dict(options))

    return functools.wraps(CHECKS[check_name])(run)
