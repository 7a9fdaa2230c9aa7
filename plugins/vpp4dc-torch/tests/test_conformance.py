"""The conformance kit (vpp4dc.testing) on every torch matcher, with the reference weights."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")

from vpp4dc.testing import check_matcher  # noqa: E402

REF = Path(__file__).resolve().parents[3].parent / "shared" / "reference"
RANDOM = "random reference weights: the network is untrained, so it cannot recover disparities"
CASES = [
    ("psmnet", REF / "psmnet" / "psmnet-kitti2015.tar", {}, {}),
    ("raft-stereo", REF / "raftstereo-default.random.pth", {"iters": 2},
     {"constant_shift": RANDOM, "virtual_pattern_plane": RANDOM}),
    ("igev-stereo", REF / "igev-stereo.random.pth", {"iters": 1},
     {"constant_shift": RANDOM, "virtual_pattern_plane": RANDOM}),
]


@pytest.mark.parametrize("name,weights,options,expected", CASES, ids=[c[0] for c in CASES])
def test_torch_matchers_pass_the_kit(name, weights, options, expected):
    if not weights.exists():
        pytest.skip(f"needs {weights} (not present here)")
    results = check_matcher(name, options={"weights": str(weights), **options}, expected_failures=expected,
                            on_fail="return")
    by = {r.check: r for r in results}
    failed = {c: r.message for c, r in by.items() if r.status == "fail"}
    assert not failed, failed
    for check in expected:  # the random-weight networks really fail the accuracy checks
        assert by[check].status == "xfail", (check, by[check])
