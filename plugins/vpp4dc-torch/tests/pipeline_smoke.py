"""A shared check of the torch matcher tests: a matcher completes a small frame through the pipeline."""

from __future__ import annotations

from typing import Any

import numpy as np

from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.completion.pipeline import Completion, Pipeline, plausible_depth_range
from vpp4dc.errors import PluginError
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.datasets.hint_sampling import sample_random_hints


class _Recorder:
    """Passes every call to ``matcher`` and keeps its last raw output."""

    def __init__(self, matcher: Any) -> None:
        self.matcher = matcher
        self.info = matcher.info
        self.raw: np.ndarray | None = None

    def compute(self, left: Any, right: Any, **options: Any) -> Any:
        self.raw = self.matcher.compute(left, right, **options)
        return self.raw


def complete_small_frame(matcher: Any) -> Completion | None:
    """Run ``matcher`` on a 50x70 fronto-parallel scene (5 % hints) and check the output contract
    and the padding to multiples of 32; returns the completion (None when the pipeline rightly
    refuses a frame where no output of the matcher, e.g. of random weights, is a plausible depth)."""
    g = np.random.default_rng(3)
    h, w = 50, 70
    image = g.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    depth = np.full((h, w), 4.0, np.float32)
    sparse, _ = sample_random_hints(depth, density=0.05, seed=1)
    rig = VirtualRig(Intrinsics(100.0, 100.0, w / 2, h / 2), baseline=0.2)
    recorder = _Recorder(matcher)
    try:
        out = Pipeline(rig=rig, matcher=recorder).complete(image, sparse)
    except PluginError as exc:
        # random weights: issue 16 item 5 refuses a frame where no matcher depth is plausible; check
        # that the refusal is right (the raw output keeps the contract, and none of it is plausible)
        assert "gave no usable disparity" in str(exc)
        raw = recorder.raw
        assert raw is not None and raw.dtype == np.float32 and raw.shape[0] % 32 == 0 and raw.shape[1] % 32 == 0
        near, far = plausible_depth_range(sparse[sparse > 0])
        with np.errstate(divide="ignore", invalid="ignore"):
            z = rig.bf / raw
        assert not ((z >= near) & (z <= far)).any()
        return None
    assert out.depth.shape == (h, w) and out.disparity.shape == (h, w)
    assert out.disparity.dtype == np.float32
    finite = np.isfinite(out.disparity)
    assert (out.disparity[finite] >= 0).all()
    assert out.pair.left.shape[0] % 32 == 0 and out.pair.left.shape[1] % 32 == 0
    return out
