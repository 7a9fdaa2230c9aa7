"""Shared fixtures."""

from __future__ import annotations

import numpy as np
import pytest

from vpp4dc.matching import registry as plugins


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def plane_scene() -> dict[str, np.ndarray]:
    """A textured 96x160 image and the depth of a slanted plane (2.5..5 m), f = 200 px."""
    g = np.random.default_rng(7)
    h, w = 96, 160
    image = g.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    xs = np.arange(w, dtype=np.float32)[None, :]
    depth = np.broadcast_to(2.5 + 2.5 * xs / (w - 1), (h, w)).astype(np.float32).copy()
    return {"image": image, "depth": depth}


# Fuzzing profiles of tests/test_fuzz.py (selected there: VPP4DC_FUZZ=long picks the long one).
# CI: few examples, derandomized so a run cannot flake; long: many random examples, for
# benchmarks/fuzz_long.py.
from hypothesis import settings  # noqa: E402

settings.register_profile("vpp4dc-fuzz-ci", max_examples=25, deadline=None, derandomize=True)
settings.register_profile("vpp4dc-fuzz-long", max_examples=1500, deadline=None, print_blob=True)


@pytest.fixture
def site(tmp_path, monkeypatch):
    """An empty site-packages folder on sys.path, with the plugin registry reset around the test."""
    site = tmp_path / "site"
    site.mkdir()
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.delenv(plugins.STRICT_ENV, raising=False)
    plugins.reset()
    yield site
    plugins.reset()
