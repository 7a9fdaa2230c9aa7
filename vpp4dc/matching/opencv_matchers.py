"""OpenCV stereo matchers, the core's default matchers: semi-global (``"sgm"``) and block
matching (``"bm"``).

They ship with the core distribution (which already depends on ``opencv-python-headless``)
and are registered by [`vpp4dc.matching.default_plugins`][vpp4dc.matching.default_plugins] through the core's own ``vpp4dc``
entry point, exactly like a third-party plugin. (They used to be the separate distribution
``vpp4dc-opencv``, module ``vpp4dc_opencv``.)

Both matchers follow [`vpp4dc.matching.matcher.StereoMatcher`][vpp4dc.matching.matcher.StereoMatcher]:

* inputs are float32 ``(H, W, C)`` images (``C`` 1 or 3; ``(H, W)`` is accepted too) with values
  in 0..255; they are rounded and clipped to uint8 in a copy, never modified;
* the output is a float32 ``(H, W)`` disparity in pixels referenced to ``left``, with NaN where
  OpenCV gives no estimate (its invalid marker) and where the disparity is not positive;
* ``context`` and ``hints`` are ignored (``info.uses_context`` and ``info.uses_hints`` are False);
* with ``adapt_range=True`` (the default) ``info.adapts_range`` is True and the pipeline passes
  ``disparity_range=(lo, hi)``, the hints' disparity range: the search then covers
  ``lo / RANGE_FACTOR - RANGE_MARGIN_PX .. hi * RANGE_FACTOR + RANGE_MARGIN_PX`` (rounded out to
  a multiple of 16 as OpenCV requires) inside the configured ``min_disparity ..
  min_disparity + num_disparities - 1``, never beyond it (`SGMMatcher.search_range`).
  SGM's cost grows with the number of disparities searched: a KITTI frame whose hints span
  4.5..70 px searches 0..111 instead of 0..191;
* OpenCV cannot match the leftmost ``min_disparity + num_disparities`` columns, so both views
  are padded on the left by that many columns (edge replication) before matching and the
  result is cropped back: every column can get an estimate. A block-wide margin is added on
  the right too (so tiny images pass OpenCV's size checks) and, for block matching, half a
  block at the top and bottom (StereoBM leaves those rows empty otherwise).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError
from vpp4dc.matching.matcher import MatcherInfo
from vpp4dc.validation import check_memory, integer_option

__all__ = ["BMMatcher", "RANGE_FACTOR", "RANGE_MARGIN_PX", "SGMMatcher"]

#: The per-frame search range (``adapt_range=True``) widens the hints' disparity range
#: ``lo .. hi`` to ``lo / RANGE_FACTOR - RANGE_MARGIN_PX .. hi * RANGE_FACTOR + RANGE_MARGIN_PX``:
#: the scene may hold surfaces nearer (or farther) than any hint, more so with few hints.
#: Chosen on ../shared/data (docs/tuning.md: KITTI DC, NYU v2, Middlebury, DDAD-like at 5 % and
#: at 500 hints, no metric worse than the full 0..191 search).
RANGE_FACTOR = 1.25
RANGE_MARGIN_PX = 8

_SGBM_MODES: dict[str, int] = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}

_BM_PREFILTERS: dict[str, int] = {
    "xsobel": cv2.StereoBM_PREFILTER_XSOBEL,
    "normalized_response": cv2.StereoBM_PREFILTER_NORMALIZED_RESPONSE,
}


# --------------------------------------------------------------------------- option checks


_int = integer_option


def _in_range(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    v = _int(name, value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        if hi is None:
            what = f">= {lo}"
        elif lo is None:
            what = f"<= {hi}"
        else:
            what = f"in {lo}..{hi}"
        raise ValueError(f"{name}: must be {what}, got {v}")
    return v


def _num_disparities(value: Any) -> int:
    v = _int("num_disparities", value)
    if v <= 0 or v % 16:
        raise ValueError(f"num_disparities: must be a positive multiple of 16, got {v}")
    return v


def _flag(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: must be True or False, got {value!r}")
    return bool(value)


def _odd(name: str, value: Any, lo: int, hi: int) -> int:
    v = _int(name, value)
    if v % 2 == 0 or not lo <= v <= hi:
        raise ValueError(f"{name}: must be an odd integer in {lo}..{hi}, got {v}")
    return v


# --------------------------------------------------------------------------- image handling


def _as_uint8_views(
    left: NDArray[np.float32], right: NDArray[np.float32], grey: bool
) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """Check the two views and return uint8 copies, ``(H, W)`` or ``(H, W, 3)``."""
    views = []
    for name, img in (("left", left), ("right", right)):
        arr = np.asarray(img)
        if arr.ndim == 2:
            arr = arr[:, :, None]
        if arr.ndim != 3 or arr.shape[2] not in (1, 3):
            raise InputError(f"{name}: expected shape (H, W, C) with C 1 or 3, got {np.shape(img)}")
        if arr.shape[0] < 1 or arr.shape[1] < 1:
            raise InputError(f"{name}: image is empty, shape {arr.shape}")
        if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
            raise InputError(f"{name}: dtype {arr.dtype} is not numeric; expected float32 0..255")
        views.append(arr)
    if views[0].shape != views[1].shape:
        raise InputError(
            f"left has shape {np.shape(left)} but right has shape {np.shape(right)}; "
            "they must match"
        )
    out = []
    for name, arr in zip(("left", "right"), views):
        f: NDArray[Any] = arr.astype(np.float32)  # always a copy: the input is never touched
        if not np.isfinite(f).all():
            raise InputError(f"{name}: contains NaN or inf values")
        if grey and f.shape[2] == 3:
            f = cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)[:, :, None]
        u8 = np.clip(np.rint(f), 0, 255).astype(np.uint8)
        out.append(u8[:, :, 0] if u8.shape[2] == 1 else np.ascontiguousarray(u8))
    return out[0], out[1]


def _match(
    matcher: Any,
    left: NDArray[np.uint8],
    right: NDArray[np.uint8],
    border: tuple[int, int, int, int],
    min_disparity: int,
) -> NDArray[np.float32]:
    """Run an OpenCV matcher on padded views and return float32 pixels with NaN holes.

    ``border`` is ``(top, bottom, left, right)``: that many rows/columns are added to both
    views by edge replication, then cropped away from the result.
    """
    h, w = left.shape[:2]
    top, _, lft, _ = border
    views: list[NDArray[Any]] = [left, right]
    if any(border):
        views = [cv2.copyMakeBorder(v, *border, cv2.BORDER_REPLICATE) for v in views]
    fixed = matcher.compute(views[0], views[1])  # int16, 4 fractional bits
    fixed = fixed[top : top + h, lft : lft + w]
    disp = fixed.astype(np.float32) / np.float32(cv2.StereoMatcher_DISP_SCALE)
    disp[(disp < min_disparity) | (disp <= 0)] = np.nan
    return np.ascontiguousarray(disp)


class _OpenCVMatcher:
    """Shared plumbing: options dict, repr, equality, pickling (no OpenCV object is kept)."""

    _name = ""
    _description = ""

    def __init__(self, options: dict[str, Any]) -> None:
        self._options = options

    @property
    def options(self) -> dict[str, Any]:
        """The matcher's options (a copy), as passed to the constructor after validation."""
        return dict(self._options)

    @property
    def info(self) -> MatcherInfo:
        """Declared capabilities: CPU only, no context, any input size; ``adapts_range`` when
        ``adapt_range`` is on."""
        o = self._options
        return MatcherInfo(
            name=self._name,
            description=self._description,
            max_disparity=float(o["num_disparities"] - 1 + o["min_disparity"]),
            divisor=1,
            uses_context=False,
            needs_gpu=False,
            adapts_range=bool(o["adapt_range"]),
        )

    def search_range(self, disparity_range: tuple[float, float] | None = None) -> tuple[int, int]:
        """``(min_disparity, num_disparities)`` OpenCV searches for a frame whose hints span
        ``disparity_range = (lo, hi)`` pixels (None, or ``adapt_range=False``: the configured range).

        The range is ``lo / RANGE_FACTOR - RANGE_MARGIN_PX .. hi * RANGE_FACTOR + RANGE_MARGIN_PX``
        rounded out (the count to a multiple of 16), kept inside the configured
        ``min_disparity .. min_disparity + num_disparities - 1`` (at least 16 disparities).

        ```pycon
        >>> SGMMatcher().search_range((4.5, 70.0))
        (0, 112)
        >>> SGMMatcher().search_range((60.0, 100.0))
        (40, 96)
        >>> SGMMatcher(adapt_range=False).search_range((4.5, 70.0))
        (0, 192)

        ```

        Raises:
            InputError: ``disparity_range`` is not two finite numbers ``0 <= lo <= hi``.
        """
        o = self._options
        lo0, n0 = int(o["min_disparity"]), int(o["num_disparities"])
        if disparity_range is None or not o["adapt_range"]:
            return lo0, n0
        try:
            lo, hi = (float(v) for v in disparity_range)
        except (TypeError, ValueError):
            raise InputError(f"disparity_range: expected (lo, hi) in pixels, got {disparity_range!r}") from None
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= hi):
            raise InputError(f"disparity_range: expected finite 0 <= lo <= hi pixels, got {disparity_range!r}")
        top = lo0 + n0  # one past the largest disparity configured
        first = min(max(lo0, int(np.floor(lo / RANGE_FACTOR)) - RANGE_MARGIN_PX), top - 16)
        last = min(float(top - 1), hi * RANGE_FACTOR + RANGE_MARGIN_PX)
        count = max(16, 16 * int(np.ceil((last - first + 1) / 16)))  # <= n0 as lo0 <= first, last < top
        return min(first, top - count), count  # rounded out downwards where it would pass the top

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self._options.items())
        return f"{type(self).__name__}({args})"

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return self._options == other._options  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash((type(self).__name__, tuple(self._options.items())))

    def __getstate__(self) -> dict[str, Any]:
        return {"options": dict(self._options)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._options = dict(state["options"])

    def _pad(self, search: tuple[int, int]) -> int:
        """Columns OpenCV cannot match for a ``(min_disparity, num_disparities)`` search."""
        return max(0, search[0] + search[1])


# --------------------------------------------------------------------------- SGM


class SGMMatcher(_OpenCVMatcher):
    """Semi-global (block) matching, ``cv2.StereoSGBM``; registry name ``"sgm"``.

    The defaults suit virtual-pattern pairs (sparse random-coloured patches on black, identical
    in both views) and were tuned on real frames (KITTI DC, NYU v2, Middlebury, DDAD-like, at 5 %
    and at 500 hints; ``docs/tuning.md``): a 5x5 block, all 8 aggregation paths (``mode="hh"``),
    a weak small-step penalty ``P1 = 2*C*block_size**2`` with the usual ``P2 = 32*C*block_size**2``,
    a firm uniqueness check (15 %), light speckle filtering (blobs up to 50 px, 2 px range) and a
    1 px left-right check. ``mode="sgbm"`` is about 2x faster and uses less memory, at some
    accuracy cost on sparse or slanted scenes.

    Two OpenCV behaviours to know: ``disp12_max_diff <= 0`` acts as 1 (StereoSGBM's left-right
    check cannot be switched off), and ``pre_filter_cap`` values below 15 act as 15.

    Args:
        num_disparities: disparity search range in pixels, a positive multiple of 16; the
            largest disparity returned is ``min_disparity + num_disparities - 1``.
        block_size: matching window side, odd, 1..31 (17 is the reference VPP code's setting).
        mode: ``"sgbm"`` (5 paths), ``"hh"`` (full 8 paths, more memory), ``"3way"`` (faster
            3-pass variant) or ``"hh4"`` (4 paths).
        p1: smoothness penalty for disparity changes of 1 px; None means ``2 * C * block_size**2``
            with ``C`` the number of input channels (OpenCV's sample uses ``8 * C * block_size**2``).
        p2: penalty for larger changes, must be > p1; None means ``32 * C * block_size**2``.
        uniqueness_ratio: margin in percent by which the best cost must beat the second best
            (0 disables the check), 0..100.
        speckle_window_size: largest connected blob (pixels) considered a speckle and removed;
            0 disables speckle filtering.
        speckle_range: largest disparity variation (pixels) inside one connected component.
        disp12_max_diff: largest left-right consistency difference in pixels (values <= 0 act
            as 1 in OpenCV's StereoSGBM).
        pre_filter_cap: clip value of the x-derivative prefilter, 1..255 (below 15 acts as 15).
        min_disparity: smallest disparity searched, >= 0.
        adapt_range: search only the frame's hint disparity range plus a margin, inside the
            configured one (`search_range`; ``info.adapts_range``). False: always search
            ``min_disparity .. min_disparity + num_disparities - 1``.
    """

    _name = "sgm"
    _description = "OpenCV semi-global block matching (cv2.StereoSGBM), CPU"

    def __init__(
        self,
        *,
        num_disparities: int = 192,
        block_size: int = 5,
        mode: str = "hh",
        p1: int | None = None,
        p2: int | None = None,
        uniqueness_ratio: int = 15,
        speckle_window_size: int = 50,
        speckle_range: int = 2,
        disp12_max_diff: int = 1,
        pre_filter_cap: int = 15,
        min_disparity: int = 0,
        adapt_range: bool = True,
    ) -> None:
        if not isinstance(mode, str) or mode.lower() not in _SGBM_MODES:
            raise ValueError(f"mode: must be one of {sorted(_SGBM_MODES)}, got {mode!r}")
        p1v = None if p1 is None else _in_range("p1", p1, 0)
        p2v = None if p2 is None else _in_range("p2", p2, 0)
        if p1v is not None and p2v is not None and p2v <= p1v:
            raise ValueError(f"p2: must be greater than p1 ({p1v}), got {p2v}")
        super().__init__(
            {
                "num_disparities": _num_disparities(num_disparities),
                "block_size": _odd("block_size", block_size, 1, 31),
                "mode": mode.lower(),
                "p1": p1v,
                "p2": p2v,
                "uniqueness_ratio": _in_range("uniqueness_ratio", uniqueness_ratio, 0, 100),
                "speckle_window_size": _in_range("speckle_window_size", speckle_window_size, 0),
                "speckle_range": _in_range("speckle_range", speckle_range, 0),
                "disp12_max_diff": _int("disp12_max_diff", disp12_max_diff),
                "pre_filter_cap": _in_range("pre_filter_cap", pre_filter_cap, 1, 255),
                "min_disparity": _in_range("min_disparity", min_disparity, 0),
                "adapt_range": _flag("adapt_range", adapt_range),
            }
        )

    def penalties(self, channels: int) -> tuple[int, int]:
        """The ``(P1, P2)`` used for inputs with ``channels`` channels (explicit or default)."""
        o = self._options
        area = channels * o["block_size"] ** 2
        p1 = o["p1"] if o["p1"] is not None else 2 * area
        p2 = o["p2"] if o["p2"] is not None else 32 * area
        if p2 <= p1:
            raise ValueError(
                f"p2: must be greater than p1; got p1={p1}, p2={p2} for {channels}-channel input "
                "(set both explicitly)"
            )
        return p1, p2

    def memory_bytes(self, shape: tuple[int, int], disparity_range: tuple[float, float] | None = None) -> int:
        """Estimated bytes OpenCV allocates to match an ``(H, W)`` pair: the full-image modes
        (``hh``, ``hh4``) hold two 16-bit cost volumes, ``4 · H · (W + pad) · num_disparities``
        (measured: 728 MB for 800x1200 at 192 disparities, estimate 819 MB; 36.9 GB at
        6000x8000); the row-by-row modes (``sgbm``, ``3way``) a few rows of it."""
        h, w = int(shape[0]), int(shape[1])
        o = self._options
        search = self.search_range(disparity_range)
        rows = h if o["mode"] in ("hh", "hh4") else 8 * o["block_size"]
        return 4 * rows * (w + self._pad(search) + o["block_size"]) * search[1]

    def compute(
        self,
        left: NDArray[np.float32],
        right: NDArray[np.float32],
        *,
        context: NDArray[np.float32] | None = None,
        hints: NDArray[np.float32] | None = None,
        disparity_range: tuple[float, float] | None = None,
    ) -> NDArray[np.float32]:
        """Disparity of ``left`` w.r.t. ``right``.

        Args:
            left: ``(H, W, C)`` float32 0..255 reference view (``C`` 1 or 3).
            right: ``(H, W, C)`` float32 0..255 target view (camera to the right).
            context: ignored (``info.uses_context`` is False).
            hints: ignored (``info.uses_hints`` is False).
            disparity_range: ``(lo, hi)`` pixels, the hints' disparity range: the search is
                narrowed to it plus a margin (`search_range`); None = the full range.

        Returns:
            ``(H, W)`` float32 disparity in pixels, > 0, NaN where there is no estimate.

        Raises:
            InputError: the estimated memory ([`memory_bytes`][vpp4dc.matching.opencv_matchers.SGMMatcher.memory_bytes]) exceeds what is available.
        """
        lu, ru = _as_uint8_views(left, right, grey=False)
        o = self._options
        search = self.search_range(disparity_range)
        check_memory(self.memory_bytes(lu.shape[:2], disparity_range), f"sgm (mode={o['mode']!r}, num_disparities="
                     f"{search[1]}) on a {lu.shape[0]}x{lu.shape[1]} pair",
                     "use mode='sgbm' (row by row, far less memory), lower num_disparities, or downscale the frame")
        p1, p2 = self.penalties(1 if lu.ndim == 2 else lu.shape[2])
        sgbm = cv2.StereoSGBM.create(
            minDisparity=search[0],
            numDisparities=search[1],
            blockSize=o["block_size"],
            P1=p1,
            P2=p2,
            disp12MaxDiff=o["disp12_max_diff"],
            preFilterCap=o["pre_filter_cap"],
            uniquenessRatio=o["uniqueness_ratio"],
            speckleWindowSize=o["speckle_window_size"],
            speckleRange=o["speckle_range"],
            mode=_SGBM_MODES[o["mode"]],
        )
        # Left: the columns OpenCV cannot match. Right: room for the window, so that images
        # narrower than the block still satisfy OpenCV's width check.
        border = (0, 0, self._pad(search), o["block_size"])
        return _match(sgbm, lu, ru, border, search[0])


# --------------------------------------------------------------------------- BM


class BMMatcher(_OpenCVMatcher):
    """Local block matching, ``cv2.StereoBM``, on grey images; registry name ``"bm"``.

    Colour inputs are converted to grey (ITU-R BT.601 weights) inside. Block matching needs
    texture everywhere; it suits real textured pairs better than sparse virtual patterns.

    Args:
        num_disparities: disparity search range in pixels, a positive multiple of 16.
        block_size: matching window side, odd, 5..255.
        texture_threshold: minimum summed prefiltered texture in the window; below it the
            pixel is left without estimate. 0 disables the check.
        uniqueness_ratio: margin in percent by which the best cost must beat the second best,
            0..100 (0 disables the check).
        pre_filter_type: ``"xsobel"`` (x-derivative) or ``"normalized_response"``.
        pre_filter_size: window of the normalized-response prefilter, odd, 5..255.
        pre_filter_cap: clip value of the prefiltered image, 1..63.
        speckle_window_size: largest connected blob (pixels) considered a speckle and removed;
            0 disables speckle filtering.
        speckle_range: largest disparity variation (pixels) inside one connected component.
        disp12_max_diff: largest left-right consistency difference in pixels; negative disables.
        min_disparity: smallest disparity searched, >= 0.
        adapt_range: search only the frame's hint disparity range plus a margin (see
            `SGMMatcher.search_range`).
    """

    _name = "bm"
    _description = "OpenCV block matching (cv2.StereoBM) on grey images, CPU"

    def __init__(
        self,
        *,
        num_disparities: int = 192,
        block_size: int = 9,
        texture_threshold: int = 10,
        uniqueness_ratio: int = 5,
        pre_filter_type: str = "xsobel",
        pre_filter_size: int = 9,
        pre_filter_cap: int = 31,
        speckle_window_size: int = 0,
        speckle_range: int = 2,
        disp12_max_diff: int = 1,
        min_disparity: int = 0,
        adapt_range: bool = True,
    ) -> None:
        if not isinstance(pre_filter_type, str) or pre_filter_type.lower() not in _BM_PREFILTERS:
            raise ValueError(
                f"pre_filter_type: must be one of {sorted(_BM_PREFILTERS)}, got {pre_filter_type!r}"
            )
        super().__init__(
            {
                "num_disparities": _num_disparities(num_disparities),
                "block_size": _odd("block_size", block_size, 5, 255),
                "texture_threshold": _in_range("texture_threshold", texture_threshold, 0),
                "uniqueness_ratio": _in_range("uniqueness_ratio", uniqueness_ratio, 0, 100),
                "pre_filter_type": pre_filter_type.lower(),
                "pre_filter_size": _odd("pre_filter_size", pre_filter_size, 5, 255),
                "pre_filter_cap": _in_range("pre_filter_cap", pre_filter_cap, 1, 63),
                "speckle_window_size": _in_range("speckle_window_size", speckle_window_size, 0),
                "speckle_range": _in_range("speckle_range", speckle_range, 0),
                "disp12_max_diff": _int("disp12_max_diff", disp12_max_diff),
                "min_disparity": _in_range("min_disparity", min_disparity, 0),
                "adapt_range": _flag("adapt_range", adapt_range),
            }
        )

    def compute(
        self,
        left: NDArray[np.float32],
        right: NDArray[np.float32],
        *,
        context: NDArray[np.float32] | None = None,
        hints: NDArray[np.float32] | None = None,
        disparity_range: tuple[float, float] | None = None,
    ) -> NDArray[np.float32]:
        """Disparity of ``left`` w.r.t. ``right`` (grey matching; colour is converted).

        Args:
            left: ``(H, W, C)`` float32 0..255 reference view (``C`` 1 or 3).
            right: ``(H, W, C)`` float32 0..255 target view (camera to the right).
            context: ignored (``info.uses_context`` is False).
            hints: ignored (``info.uses_hints`` is False).
            disparity_range: ``(lo, hi)`` pixels, the hints' disparity range: the search is
                narrowed to it plus a margin (`search_range`); None = the full range.

        Returns:
            ``(H, W)`` float32 disparity in pixels, > 0, NaN where there is no estimate.
        """
        lu, ru = _as_uint8_views(left, right, grey=True)
        o = self._options
        search = self.search_range(disparity_range)
        bm = cv2.StereoBM.create(numDisparities=search[1], blockSize=o["block_size"])
        bm.setMinDisparity(search[0])
        bm.setTextureThreshold(o["texture_threshold"])
        bm.setUniquenessRatio(o["uniqueness_ratio"])
        bm.setPreFilterType(_BM_PREFILTERS[o["pre_filter_type"]])
        bm.setPreFilterSize(o["pre_filter_size"])
        bm.setPreFilterCap(o["pre_filter_cap"])
        bm.setSpeckleWindowSize(o["speckle_window_size"])
        bm.setSpeckleRange(o["speckle_range"])
        bm.setDisp12MaxDiff(o["disp12_max_diff"])
        # StereoBM leaves block_size // 2 rows at the top and bottom without estimate, and needs
        # images larger than one block: pad rows (one more at the bottom) and a block on the right.
        half = o["block_size"] // 2
        border = (half, half + 1, self._pad(search), o["block_size"])
        return _match(bm, lu, ru, border, search[0])
