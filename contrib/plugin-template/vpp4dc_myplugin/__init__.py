"""A vpp4dc matcher plugin skeleton: copy, rename, implement ``MyMatcher.compute``.

The contract (see the project's ``docs/plugins.md`` and ``vpp4dc/matching/matcher.py``):

* ``compute(left, right, *, context=None, hints=None)`` receives two float32 ``(H, W, C)`` images
  (``C`` 1 or 3) with values in 0..255. ``left`` is the reference view; the target camera is
  to the right, so a point at column ``x`` in ``left`` is at ``x - d`` in ``right``.
  Never modify the inputs.
* It returns a float32 ``(H, W)`` disparity in pixels referenced to ``left``, ``>= 0``,
  NaN where there is no estimate, never inf.
* ``info`` (a :class:`vpp4dc.matching.matcher.MatcherInfo`) must tell the truth: ``max_disparity`` is
  never exceeded, ``divisor`` is the multiple the height and width must be (the pipeline
  pads), ``uses_context`` False means ``context`` is ignored, ``uses_hints`` False means
  ``hints`` (the hints' virtual disparities, ``(H, W)`` float32, NaN where none) is ignored.
* ``info.name`` is the name you register the matcher under (``create_matcher`` checks it).
* The matcher must be picklable and deterministic, and ``create_matcher("mymatcher", **opts)``
  must rebuild an equivalent one.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

import vpp4dc
from vpp4dc.matching.matcher import MatcherInfo

__all__ = ["MyMatcher", "register_matchers"]
__version__ = "0.1.0"


class MyMatcher:
    """One line that ``vpp4dc plugins`` shows."""

    def __init__(self, *, max_disparity: int = 64) -> None:
        if int(max_disparity) < 1:
            raise ValueError(f"max_disparity: must be >= 1, got {max_disparity}")
        self.max_disparity = int(max_disparity)
        self.info = MatcherInfo(
            name="mymatcher",
            description="my matcher",
            max_disparity=float(self.max_disparity),
            divisor=1,  # e.g. 32 for a network that downsamples 5 times
            uses_context=False,  # True to receive the real RGB image as ``context=``
        )

    def compute(
        self, left: NDArray[np.float32], right: NDArray[np.float32], *, context: NDArray[np.float32] | None = None,
        hints: NDArray[np.float32] | None = None,
    ) -> NDArray[np.float32]:
        """Left-referenced disparity of ``left`` w.r.t. ``right``."""
        # TODO: return np.ndarray, dtype float32, shape left.shape[:2] == (H, W), holding the
        # disparity d >= 0 in pixels of each left pixel (its match is at x - d in `right`),
        # np.nan where you have no estimate (e.g. x - d < 0, failed consistency check), no inf,
        # no value above self.max_disparity. Work on copies: never modify `left` or `right`.
        raise NotImplementedError("MyMatcher.compute: implement the matcher (see the comment above)")


@vpp4dc.hookimpl
def register_matchers(register):
    """Register the matcher under the name users pass to ``create_matcher`` / ``--matcher``."""
    register("mymatcher", MyMatcher)
