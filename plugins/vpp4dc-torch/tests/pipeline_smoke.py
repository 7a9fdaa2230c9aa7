"""A shared check of the torch matcher tests: a matcher completes a small frame through the pipeline."""

from __future__ import annotations

from typing import Any

import numpy as np

from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.completion.pipeline import Completion, Pipeline
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.datasets.hint_sampling import sample_random_hints


def complete_small_frame(matcher: Any) -> Completion:
    """Run ``matcher`` on a 50x70 fronto-parallel scene (5 % hints) and check the output contract
    and the padding to multiples of 32; returns the completion."""
    g = np.random.default_rng(3)
    h, w = 50, 70
    image = g.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    depth = np.full((h, w), 4.0, np.float32)
    sparse, _ = sample_random_hints(depth, density=0.05, seed=1)
    rig = VirtualRig(Intrinsics(100.0, 100.0, w / 2, h / 2), baseline=0.2)
    out = Pipeline(rig=rig, matcher=matcher).complete(image, sparse)
    assert out.depth.shape == (h, w) and out.disparity.shape == (h, w)
    assert out.disparity.dtype == np.float32
    finite = np.isfinite(out.disparity)
    assert (out.disparity[finite] >= 0).all()
    assert out.pair.left.shape[0] % 32 == 0 and out.pair.left.shape[1] % 32 == 0
    return out
