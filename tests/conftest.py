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


@pytest.fixture
def plane_frame(tmp_path, plane_scene) -> dict:
    """`plane_scene` written as ``complete`` reads it: ``image`` (PNG) and ``sparse`` (KITTI-style
    uint16 PNG with 800 hints, seed 0) paths, with the arrays ``rgb`` and ``depth`` (f = 200 px,
    intrinsics ``200,200,80,48``)."""
    import cv2

    from vpp4dc.io import write_depth

    img = tmp_path / "frame.png"
    cv2.imwrite(str(img), cv2.cvtColor(plane_scene["image"], cv2.COLOR_RGB2BGR))
    sparse = np.zeros_like(plane_scene["depth"])
    idx = np.random.default_rng(0).choice(sparse.size, 800, replace=False)
    sparse.flat[idx] = plane_scene["depth"].flat[idx]
    write_depth(tmp_path / "sparse.png", sparse, format="kitti")
    return {"image": img, "sparse": tmp_path / "sparse.png", "rgb": plane_scene["image"], "depth": plane_scene["depth"]}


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
