from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.errors import InputError
from vpp4dc.projection.pattern import RandomPattern
from vpp4dc.completion.pipeline import Pipeline
from vpp4dc.geometry.rig import VirtualRig


class EchoMatcher:
    """Returns the hint disparities it can read back from nothing: used only to build pipelines."""

    from vpp4dc.matching.matcher import MatcherInfo

    info = MatcherInfo(name="echo")

    def compute(self, left, right, *, context=None, hints=None):
        return np.full(left.shape[:2], np.nan, np.float32)


def test_rig_validation():
    K = Intrinsics(100, 120, 10, 20)
    with pytest.raises(InputError, match="baseline"):
        VirtualRig(K, baseline=0)
    with pytest.raises(InputError, match="baseline"):
        VirtualRig(K, baseline=-0.5)
    with pytest.raises(InputError, match="direction"):
        VirtualRig(K, baseline=1, direction="up")
    assert VirtualRig(K, 0.5).focal == 100
    assert VirtualRig(K, 0.5, "below").focal == 120
    assert VirtualRig(K, 0.5, "above").bf == pytest.approx(60)


@pytest.mark.parametrize("direction", ["right", "left", "below", "above"])
def test_canonical_round_trip(direction):
    a = np.arange(2 * 3 * 4).reshape(2, 3, 4)
    rig = VirtualRig(Intrinsics(1, 1, 0, 0), 1.0, direction)
    assert np.array_equal(rig.from_canonical(rig.to_canonical(a)), a)
    assert rig.canonical_shape((2, 3)) == rig.to_canonical(a).shape[:2]


@pytest.mark.parametrize("direction,dy,dx", [("right", 0, -1), ("left", 0, 1), ("below", -1, 0), ("above", 1, 0)])
def test_point_appears_displaced_along_the_baseline(direction, dy, dx):
    """A hint at (y, x) with disparity d shows its pattern at (y + dy*d, x + dx*d) in the target."""
    h, w = 40, 50
    K = Intrinsics(fx=100, fy=100, cx=w / 2, cy=h / 2)
    rig = VirtualRig(K, baseline=0.1, direction=direction)
    depth = np.zeros((h, w), np.float32)
    y, x, d = 20, 25, 5
    depth[y, x] = rig.bf / d
    pipe = Pipeline(rig=rig, matcher=EchoMatcher(), pattern=RandomPattern(patch_size=1),
                    projector=__import__("vpp4dc.projection.projector", fromlist=["x"]).VirtualPatternProjector(pad=False))
    pair = pipe.project(None, depth)
    left = rig.from_canonical(pair.crop(pair.left))
    right = rig.from_canonical(pair.crop(pair.right))
    assert left[y, x].any()
    assert np.array_equal(right[y + dy * d, x + dx * d], left[y, x])
    assert (right.sum(axis=2) > 0).sum() == 1


@settings(max_examples=40, deadline=None)
@given(
    h=st.integers(4, 30), w=st.integers(4, 30), n=st.integers(0, 40), seed=st.integers(0, 2**16),
    flip=st.booleans(),
)
def test_vertical_rig_equals_transposed_horizontal_rig(h, w, n, seed, flip):
    g = np.random.default_rng(seed)
    image = g.integers(0, 256, (h, w, 3)).astype(np.uint8)
    depth = np.zeros((h, w), np.float32)
    idx = g.choice(h * w, size=min(n, h * w), replace=False)
    depth.flat[idx] = g.uniform(0.5, 10.0, idx.size)
    K = Intrinsics(fx=80.0, fy=90.0, cx=w / 2, cy=h / 2)
    vertical = VirtualRig(K, 0.2, "above" if flip else "below")
    horizontal = VirtualRig(K.transposed(), 0.2, "left" if flip else "right")
    pv = Pipeline(rig=vertical, matcher=EchoMatcher(), seed=seed).project(image, depth)
    ph = Pipeline(rig=horizontal, matcher=EchoMatcher(), seed=seed).project(
        np.ascontiguousarray(image.transpose(1, 0, 2)), np.ascontiguousarray(depth.T)
    )
    for field in ("left", "right", "left_mask", "right_coverage", "occluded"):
        assert np.array_equal(getattr(pv, field), getattr(ph, field)), field
    assert pv.pad_left == ph.pad_left
