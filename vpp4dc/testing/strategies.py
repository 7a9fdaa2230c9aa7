"""Hypothesis strategies for matcher and pipeline property tests.

This module imports hypothesis at its top (unlike [`vpp4dc.testing`][vpp4dc.testing]); install the
``testing`` extra to use it.

```pycon
>>> from hypothesis import given
>>> from vpp4dc.testing.strategies import stereo_pairs
>>> @given(stereo_pairs())
... def test_shape(pair):
...     left, right, disparity = pair
...     assert matcher.compute(left, right).shape == left.shape[:2]

```
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import strategies as st

from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.projection.pattern import RandomPattern
from vpp4dc.geometry.rig import VirtualRig

__all__ = ["stereo_pairs", "sparse_depths", "rigs", "patterns", "intrinsics"]


@st.composite
def stereo_pairs(
    draw: Any,
    *,
    min_side: int = 16,
    max_side: int = 64,
    channels: tuple[int, ...] = (1, 3),
    max_disparity: int = 16,
    divisor: int = 1,
) -> tuple[np.ndarray, np.ndarray, int]:
    """``(left, right, d)``: float32 ``(H, W, C)`` random-texture views with constant disparity ``d``.

    ``right[:, x - d] == left[:, x]``; ``H`` and ``W`` are multiples of ``divisor`` in
    ``min_side..max_side`` (rounded up), ``C`` one of ``channels``, ``d`` in ``0..max_disparity``.
    """
    h = draw(st.integers(min_side, max_side))
    w = draw(st.integers(min_side, max_side))
    h, w = -(-h // divisor) * divisor, -(-w // divisor) * divisor
    c = draw(st.sampled_from(channels))
    d = draw(st.integers(0, max_disparity))
    seed = draw(st.integers(0, 2**32 - 1))
    t = np.random.default_rng(seed).uniform(0.0, 255.0, size=(h, w + d, c)).astype(np.float32)
    return np.ascontiguousarray(t[:, :w]), np.ascontiguousarray(t[:, d : d + w]), d


@st.composite
def sparse_depths(
    draw: Any,
    *,
    shape: tuple[int, int] | None = None,
    min_side: int = 8,
    max_side: int = 48,
    density: tuple[float, float] = (0.0, 0.2),
    depth_range: tuple[float, float] = (0.5, 80.0),
) -> np.ndarray:
    """A float32 ``(H, W)`` sparse depth map in metres, 0 where there is no hint.

    A random fraction in ``density`` of the pixels (possibly none) has a depth in
    ``depth_range``; ``shape`` fixes the size, else each side is in ``min_side..max_side``.
    """
    if shape is None:
        shape = (draw(st.integers(min_side, max_side)), draw(st.integers(min_side, max_side)))
    frac = draw(st.floats(*density))
    seed = draw(st.integers(0, 2**32 - 1))
    g = np.random.default_rng(seed)
    mask = g.random(shape) < frac
    out = np.zeros(shape, dtype=np.float32)
    out[mask] = g.uniform(*depth_range, size=int(mask.sum())).astype(np.float32)
    return out


@st.composite
def intrinsics(draw: Any, *, width: int = 64, height: int = 48) -> Intrinsics:
    """Pinhole intrinsics for a ``width x height`` image: focal 20..2000 px, principal point inside."""
    fx = draw(st.floats(20.0, 2000.0))
    fy = draw(st.one_of(st.just(fx), st.floats(20.0, 2000.0)))
    cx = draw(st.floats(0.0, float(width - 1)))
    cy = draw(st.floats(0.0, float(height - 1)))
    return Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy)


@st.composite
def rigs(
    draw: Any, *, width: int = 64, height: int = 48, directions: tuple[str, ...] = ("right", "left", "below", "above")
) -> VirtualRig:
    """A [`VirtualRig`][vpp4dc.geometry.rig.VirtualRig]: random intrinsics, baseline 0.05..1 m, one of ``directions``."""
    return VirtualRig(
        draw(intrinsics(width=width, height=height)),
        baseline=draw(st.floats(0.05, 1.0)),
        direction=draw(st.sampled_from(directions)),
    )


def patterns(*, names: tuple[str, ...] | None = None) -> st.SearchStrategy:
    """A pattern: [`RandomPattern`][vpp4dc.projection.pattern.RandomPattern] variants, or registered patterns by name.

    With ``names``, each drawn name is built with [`vpp4dc.matching.registry.create_pattern`][vpp4dc.matching.registry.create_pattern]
    (default options). Without, a ``RandomPattern`` with random patch size (1..9, odd),
    colour and uniformity, none of which needs the RGB image.
    """
    if names:
        from vpp4dc.matching.registry import create_pattern

        return st.sampled_from(list(names)).map(create_pattern)
    return st.builds(
        RandomPattern,
        patch_size=st.sampled_from([1, 3, 5, 7, 9]),
        colour=st.booleans(),
        uniform=st.booleans(),
    )
