"""Test-time ensembles: N seeded variants of one frame's virtual pair, fused per pixel.

``Pipeline(..., ensemble=4)`` (``complete --ensemble 4``, a method's ``"ensemble": 4``)
paints the frame's hints with N patterns (seeds ``seed, seed + 1, ...``; optionally cycling
patch sizes and baseline factors), matches the N pairs (in one ``compute_batch`` call where
the matcher has one and the pairs share a size) and fuses the members' usable depths by the
per-pixel **median over the members that gave an estimate**. The spread across members
(``Completion.ensemble.spread``) is kept for confidence estimation.

```pycon
>>> import numpy as np
>>> depth, spread, count = fuse_median([np.array([[1.0, np.nan]]), np.array([[3.0, np.nan]]),
...                                     np.array([[2.0, 4.0]])])
>>> depth.tolist(), spread.tolist(), count.tolist()
([[2.0, 4.0]], [[1.0, 0.0]], [[3, 1]])

```
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError

__all__ = ["Ensemble", "EnsembleResult", "as_ensemble", "fuse_median"]


def _size(instance: object, attribute: attrs.Attribute, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= 64:
        raise InputError(f"ensemble size: must be an integer 1..64 (members per frame), got {value!r}")


def _tuple(value: Any) -> tuple[Any, ...]:
    if value is None:
        return ()
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise InputError(f"ensemble: expected a list, got {type(value).__name__} {value!r:.60}")
    return tuple(value)


def _patch_sizes(instance: object, attribute: attrs.Attribute, value: tuple[Any, ...]) -> None:
    from vpp4dc.projection.pattern import PATCH_SIZES

    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) not in PATCH_SIZES:
            raise InputError(f"ensemble patch_sizes: expected sizes among {PATCH_SIZES}, got {v!r}")


def _factors(instance: object, attribute: attrs.Attribute, value: tuple[Any, ...]) -> None:
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not (np.isfinite(v) and 0.1 <= v <= 10):
            raise InputError(f"ensemble baselines: factors of the rig's baseline must be numbers in 0.1..10, got {v!r}")


@attrs.frozen
class Ensemble:
    """How many variants of each frame to run, and how they differ.

    Member ``i`` (``0 <= i < size``) uses the pattern seed ``pipeline.seed + i``, the patch
    size ``patch_sizes[i % len(patch_sizes)]`` (when given; the pattern must have a
    ``patch_size``) and the baseline ``rig.baseline * baselines[i % len(baselines)]`` (when
    given). Member 0 with no patch sizes or factors is the single run.

    Attributes:
        size: members per frame, 1..64 (1 = no ensemble).
        patch_sizes: patch sides to cycle through (e.g. ``(3, 5, 7)``), or ``()``.
        baselines: factors of the rig's baseline to cycle through (e.g. ``(1.0, 0.8, 1.25)``,
            each 0.1..10), or ``()``.
    """

    size: int = attrs.field(default=1, validator=_size)
    patch_sizes: tuple[int, ...] = attrs.field(default=(), converter=_tuple, validator=_patch_sizes)
    baselines: tuple[float, ...] = attrs.field(default=(), converter=_tuple, validator=_factors)

    def member_pipelines(self, pipeline: Any) -> list[Any]:
        """The ``size`` single-run [`Pipeline`][vpp4dc.completion.pipeline.Pipeline]s of ``pipeline`` (their ``ensemble`` is None)."""
        members = []
        for i in range(self.size):
            changes: dict[str, Any] = {"seed": int(pipeline.seed) + i, "ensemble": None}
            if self.patch_sizes:
                if not attrs.has(type(pipeline.pattern)) or "patch_size" not in attrs.fields_dict(type(pipeline.pattern)):
                    raise InputError(f"ensemble patch_sizes: pattern {type(pipeline.pattern).__name__} has no patch_size")
                changes["pattern"] = attrs.evolve(pipeline.pattern, patch_size=int(self.patch_sizes[i % len(self.patch_sizes)]))
            if self.baselines:
                factor = float(self.baselines[i % len(self.baselines)])
                changes["rig"] = attrs.evolve(pipeline.rig, baseline=pipeline.rig.baseline * factor)
            members.append(attrs.evolve(pipeline, **changes))
        return members

    def as_json(self) -> int | dict[str, Any]:
        """``size`` alone when nothing else is set, else the attributes (what a method spec stores)."""
        if not self.patch_sizes and not self.baselines:
            return int(self.size)
        return {"size": int(self.size), "patch_sizes": list(self.patch_sizes), "baselines": list(self.baselines)}


def as_ensemble(value: Any) -> Ensemble | None:
    """None for None or 1, an [`Ensemble`][vpp4dc.completion.ensemble.Ensemble] for an integer N, a dict of its
    attributes or an Ensemble (None when its size is 1 and nothing else is set).

    Raises:
        InputError: anything else, or bad attributes.
    """
    if value is None:
        return None
    if isinstance(value, Ensemble):
        ens = value
    elif isinstance(value, dict):
        unknown = set(value) - {"size", "patch_sizes", "baselines"}
        if unknown:
            raise InputError(f"ensemble: unknown keys {sorted(unknown)} (expected size, patch_sizes, baselines)")
        ens = Ensemble(**value)
    elif isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        ens = Ensemble(size=int(value))
    else:
        raise InputError(f"ensemble: expected None, a member count N >= 1, a dict or an Ensemble, got "
                         f"{type(value).__name__} {value!r:.60}")
    return None if ens.size == 1 and not ens.patch_sizes and not ens.baselines else ens


@attrs.frozen(eq=False)
class EnsembleResult:
    """What an ensemble adds to a [`Completion`][vpp4dc.completion.pipeline.Completion] (``Completion.ensemble``).

    Attributes:
        members: members run (those whose matcher gave no usable estimate are not counted).
        spread: ``(H, W)`` float32 metres, the median absolute deviation of the members'
            depths from their median (0 where one member gave an estimate, NaN where none).
        count: ``(H, W)`` int16, members with a usable estimate at each pixel.
        depths: ``(members, H, W)`` float32 metres, each member's usable depth (NaN = none).
    """

    members: int
    spread: NDArray[np.float32]
    count: NDArray[np.int16]
    depths: NDArray[np.float32]


def fuse_median(depths: Sequence[Any]) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.int16]]:
    """Per-pixel median of ``N`` ``(H, W)`` depth maps (metres, NaN = no estimate) over the
    maps that have one: ``(depth, spread, count)``, each ``(H, W)``: the median (NaN where no
    map has an estimate), the median absolute deviation from it (metres; 0 where one map has
    an estimate, NaN where none) and the number of maps with an estimate.

    Raises:
        InputError: no map, or maps of different shapes.
    """
    if len(depths) == 0:
        raise InputError("fuse_median: no depth map to fuse")
    shapes = {np.shape(d) for d in depths}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise InputError(f"fuse_median: expected (H, W) maps of one shape, got {sorted(shapes)}")
    stack = np.stack([np.asarray(d, dtype=np.float32) for d in depths])
    stack[~np.isfinite(stack)] = np.nan
    count = np.isfinite(stack).sum(axis=0).astype(np.int16)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels give NaN, as documented
        median = np.nanmedian(stack, axis=0)
        spread = np.nanmedian(np.abs(stack - median[None]), axis=0)
    return median.astype(np.float32), spread.astype(np.float32), count
