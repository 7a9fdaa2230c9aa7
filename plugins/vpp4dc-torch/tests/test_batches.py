"""Batches of frames give what frame-by-frame calls give, for every torch matcher."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")

from vpp4dc.errors import InputError  # noqa: E402
from vpp4dc.matching.registry import create_matcher  # noqa: E402

REF = Path(__file__).resolve().parents[3].parent / "shared" / "reference"
CASES = [
    ("raft-stereo", REF / "raftstereo-default.random.pth", {"iters": 2}),
    ("raft-stereo", REF / "raftstereo-default.random.pth", {"iters": 2, "context_variant": True}),
    ("igev-stereo", REF / "igev-stereo.random.pth", {"iters": 1}),
    ("psmnet", REF / "psmnet" / "psmnet-kitti2015.tar", {}),
]


@pytest.mark.parametrize("name,weights,options", CASES, ids=["raft", "raft-context", "igev", "psmnet"])
def test_batch_equals_frame_by_frame(name, weights, options):
    if not weights.exists():
        pytest.skip(f"needs {weights} (not present here)")
    m = create_matcher(name, weights=str(weights), device="cpu", **options)
    g = np.random.default_rng(0)
    lefts = [g.integers(0, 256, (40, 70, 3)).astype(np.float32) for _ in range(3)]
    rights = [np.roll(x, -4, axis=1) for x in lefts]
    ctx = lefts if m.info.uses_context else None
    batch = m.compute_batch(lefts, rights, contexts=ctx)
    single = [m.compute(a, b, context=None if ctx is None else c) for a, b, c in zip(lefts, rights, lefts)]
    assert len(batch) == 3
    for b, s in zip(batch, single):
        assert b.shape == (40, 70) and b.dtype == np.float32
        np.testing.assert_allclose(b, s, atol=1e-3, equal_nan=True)
    with pytest.raises(InputError, match="shape"):
        m.compute_batch([lefts[0], lefts[1][:30]], [rights[0], rights[1][:30]],
                        contexts=None if ctx is None else ctx[:2])
