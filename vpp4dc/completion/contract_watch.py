"""Cheap contract checks the pipeline runs on a matcher's real calls.

The conformance kit ([`vpp4dc.testing`][vpp4dc.testing]) checks every rule of the matcher contract on
synthetic pairs; the pipeline repeats two of them where they cost next to nothing, so that a
broken matcher is noticed in a real run too:

* **inputs not modified**: on the first frame a matcher object computes (per process), a
  CRC-32 of each array handed to it (``left``, ``right``, ``context``, ``hints``) is taken
  before the call and compared after it (a few ms for a KITTI frame);
* **max disparity honoured**: on every frame, the largest finite disparity returned is
  compared with ``info.max_disparity`` (0.5 px of slack, as the kit's ``info_honest``).

Each problem is a ``RuntimeWarning`` (once per matcher object and problem) that names the
matcher and says to run ``vpp4dc test-matcher NAME`` (or ``check_matcher`` for a matcher that is
not registered), and an entry of the frame's ``Completion.issues`` (every frame it happens on).
The output itself is used as it is.
"""

from __future__ import annotations

import threading
import warnings
import weakref
import zlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpp4dc.matching.matcher import MatcherInfo

#: output above ``info.max_disparity`` by more than this many px is reported (as the kit's ``info_honest``)
MAX_DISPARITY_SLACK_PX = 0.5
INPUT_NAMES = ("left", "right", "context", "hints")

_lock = threading.Lock()
_seen: dict[int, Any] = {}  # id(matcher) -> weakref to it: matchers whose first frame was checked
_warned: set[tuple[int, str]] = set()  # (id(matcher), problem) already warned about


def _forget(key: int) -> None:
    with _lock:
        _seen.pop(key, None)
        for item in [w for w in _warned if w[0] == key]:
            _warned.discard(item)


def _forgetter(key: int) -> Callable[[Any], None]:
    def callback(_ref: Any) -> None:
        _forget(key)

    return callback


def first_call(matcher: object) -> bool:
    """True the first time it is asked about this matcher object (in this process), False after;
    always True for an object that cannot be weakly referenced (then every frame is checked)."""
    key = id(matcher)
    with _lock:
        ref = _seen.get(key)
        if ref is not None and ref() is matcher:
            return False
        try:
            _seen[key] = weakref.ref(matcher, _forgetter(key))
        except TypeError:  # no __weakref__ slot: cannot remember it
            return True
        return True


def input_fingerprint(arrays: Sequence[NDArray[Any] | None]) -> tuple[int | None, ...]:
    """CRC-32 of each array's bytes (None for a missing input), to tell whether a call wrote to them."""
    out: list[int | None] = []
    for a in arrays:
        if a is None:
            out.append(None)
        else:
            out.append(zlib.crc32(np.ascontiguousarray(a).view(np.uint8).data))
    return tuple(out)


def _advice(info: MatcherInfo) -> str:
    from vpp4dc.matching.registry import matcher_origin

    if matcher_origin(info.name) is not None:
        return f"run `vpp4dc test-matcher {info.name}` (the conformance kit) to see every rule it breaks"
    return ("run vpp4dc.testing.check_matcher(matcher) (the conformance kit) to see every rule it breaks; "
            f"`vpp4dc test-matcher {info.name}` once it is registered")


def contract_issues(
    matcher: object,
    fingerprint: tuple[int | None, ...] | None,
    arrays: Sequence[NDArray[Any] | None],
    disparity: NDArray[np.float32],
) -> list[str]:
    """The contract problems of one ``compute`` call, each also warned about (once per matcher).

    Args:
        matcher: the matcher (its ``info`` names it and holds ``max_disparity``).
        fingerprint: [`input_fingerprint`][vpp4dc.completion.contract_watch.input_fingerprint] of ``arrays``
            taken before the call, or None (not checked on this frame).
        arrays: ``(left, right, context, hints)`` as handed to the matcher (None where not passed).
        disparity: the matcher's checked ``(H, W)`` float32 output, in px.

    Returns:
        One message per problem (empty when the call kept the contract).
    """
    info: MatcherInfo = matcher.info  # type: ignore[attr-defined]
    problems: list[tuple[str, str]] = []
    if fingerprint is not None:
        after = input_fingerprint(arrays)
        changed = [n for n, a, b in zip(INPUT_NAMES, fingerprint, after) if a != b]
        if changed:
            problems.append(("inputs", f"matcher {info.name!r}: its compute modified its input(s) "
                                       f"{', '.join(changed)} (the contract: never write to the inputs)"))
    if info.max_disparity is not None:
        finite = disparity[np.isfinite(disparity)]
        top = float(finite.max()) if finite.size else 0.0
        if top > float(info.max_disparity) + MAX_DISPARITY_SLACK_PX:
            problems.append(("max_disparity", f"matcher {info.name!r}: its output reaches {top:.4g} px, above its "
                                              f"declared max_disparity {info.max_disparity:g} px"))
    messages = [f"{text}; {_advice(info)}" for _, text in problems]
    for (kind, _), message in zip(problems, messages):
        with _lock:
            new = (id(matcher), kind) not in _warned
            _warned.add((id(matcher), kind))
        if new:
            warnings.warn(message, RuntimeWarning, stacklevel=4)
    return messages
