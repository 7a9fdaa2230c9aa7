"""The adaptive pattern's two ways to its tap weights give the same weights, bit for bit.

``AdaptivePattern.weights`` converts the band of rows the patches reach to grey (many hints)
or only the tap pixels (few hints, cost per hint); the projector's step 1 depends on both
agreeing, border hints and every patch size included.
"""

from __future__ import annotations

import numpy as np
import pytest

from vpp4dc.geometry.hints import Hints
from vpp4dc.projection.pattern import PATCH_SIZES, AdaptivePattern


def _weights(pattern: AdaptivePattern, hints: Hints, image: np.ndarray, sparse: bool,
             monkeypatch: pytest.MonkeyPatch) -> np.ndarray:
    monkeypatch.setattr(AdaptivePattern, "_sparse", staticmethod(lambda taps, band: sparse))
    return np.asarray(pattern.weights(hints, image))


@pytest.mark.parametrize("patch_size", PATCH_SIZES)
def test_sparse_and_band_weights_agree(patch_size, monkeypatch):
    g = np.random.default_rng(patch_size)
    for trial in range(30):
        h, w = (int(v) for v in g.integers(1, 60, 2))
        n = int(g.integers(1, h * w + 1))
        flat = np.sort(g.choice(h * w, size=n, replace=False))
        if trial % 3 == 0:  # hints on the border rows and columns
            ys = g.choice([0, h - 1], n)
            xs = np.where(g.random(n) < 0.5, g.choice([0, w - 1], n), g.integers(0, w, n))
            flat = np.unique(ys * w + xs)
        hints = Hints(y=flat // w, x=flat % w, disparity=np.ones(flat.size), shape=(h, w))
        if trial % 4 == 1:  # one channel, integer grey levels
            image = g.integers(0, 256, (h, w, 1)).astype(np.float32)
        elif trial % 4 == 2:  # few grey levels: equal weights
            image = np.repeat(g.integers(0, 3, (h, w, 1)) * 100, 3, axis=2).astype(np.float32)
        else:
            image = g.uniform(0, 255, (h, w, 3)).astype(np.float32)
        pattern = AdaptivePattern(patch_size=patch_size, sigma_i=float(g.choice([1.0, 8.0, 60.0])),
                                  threshold=float(g.choice([0.0, 0.001, 0.05])))
        band = _weights(pattern, hints, image, False, monkeypatch)
        sparse = _weights(pattern, hints, image, True, monkeypatch)
        assert band.dtype == sparse.dtype == np.float32 and band.shape == sparse.shape == (patch_size**2, flat.size)
        assert np.array_equal(band, sparse)
        centre = (patch_size**2) // 2
        assert np.all(band[centre] == 1.0)  # the hint itself is always painted
