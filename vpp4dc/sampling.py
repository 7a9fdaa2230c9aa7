"""Sampling sparse hints from dense ground truth (when a dataset has no real sparse input)."""

from __future__ import annotations

import attrs
import numpy as np
from numpy.typing import NDArray

from .errors import InputError


@attrs.frozen
class HintSampling:
    """How hints were drawn, recorded next to every result that uses them.

    Attributes:
        method: ``"random"`` (uniform over valid pixels, without replacement).
        count: number of hints drawn.
        density: ``count`` / number of valid ground-truth pixels.
        seed: seed of the ``numpy.random.Generator`` used.
    """

    method: str
    count: int
    density: float
    seed: int


def sample_random_hints(
    depth: NDArray[np.floating],
    *,
    count: int | None = None,
    density: float | None = None,
    seed: int = 0,
) -> tuple[NDArray[np.float32], HintSampling]:
    """Keep a random subset of the valid pixels of a dense depth map.

    Args:
        depth: ``(H, W)`` ground-truth depth in metres, 0/NaN/inf = invalid.
        count: number of hints; or
        density: fraction (0, 1] of the valid pixels to keep.
        seed: seed of the generator.

    Returns:
        ``(H, W)`` float32 sparse depth (0 elsewhere) and the :class:`HintSampling` record.
    """
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise InputError(f"depth: expected (H, W), got shape {d.shape}")
    if (count is None) == (density is None):
        raise InputError("give exactly one of count= or density=")
    valid = np.flatnonzero(np.isfinite(d).ravel() & (d.ravel() > 0))
    if valid.size == 0:
        raise InputError("depth: no valid pixel to sample hints from")
    if density is not None:
        if not (0 < density <= 1):
            raise InputError(f"density: must lie in (0, 1], got {density!r}")
        count = max(1, int(round(density * valid.size)))
    assert count is not None
    if count < 1:
        raise InputError(f"count: must be >= 1, got {count}")
    count = min(count, valid.size)
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(valid, size=count, replace=False))
    out = np.zeros(d.size, dtype=np.float32)
    out[chosen] = d.ravel()[chosen]
    return out.reshape(d.shape), HintSampling("random", int(count), count / valid.size, int(seed))
