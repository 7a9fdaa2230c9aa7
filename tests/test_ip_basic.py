from __future__ import annotations

import numpy as np
import pytest

from vpp4dc.matching import registry as plugins
from vpp4dc.errors import InputError
from vpp4dc.completion.ip_basic import ip_basic


def test_constant_depth_stays_constant_and_fills_everything():
    sparse = np.zeros((40, 60), np.float32)
    sparse[5::4, ::3] = 7.5
    out = ip_basic(sparse)
    assert out.dtype == np.float32 and out.shape == sparse.shape
    assert np.array_equal(out, np.full_like(sparse, 7.5))  # extension fills the rows above too


def test_dilation_prefers_the_nearer_point():
    sparse = np.zeros((30, 30), np.float32)
    sparse[15, 14] = 5.0
    sparse[15, 16] = 50.0
    out = ip_basic(sparse, blur="none")
    assert out[15, 15] == pytest.approx(5.0)  # inversion makes the max filter pick the near point


def test_without_extrapolation_far_regions_stay_empty():
    sparse = np.zeros((80, 80), np.float32)
    sparse[70:72, 70:72] = 3.0
    out = ip_basic(sparse, extrapolate=False, blur="none")
    assert out[0, 0] == 0 and out[71, 71] == pytest.approx(3.0)
    assert (out > 0).sum() < 80 * 80 // 4


def test_plane_is_reconstructed_closely():
    h, w = 60, 90
    plane = (4.0 + 0.02 * np.arange(w, dtype=np.float32))[None, :].repeat(h, 0)
    sparse = np.zeros_like(plane)
    g = np.random.default_rng(0)
    idx = g.choice(h * w, h * w // 10, replace=False)
    sparse.flat[idx] = plane.flat[idx]
    out = ip_basic(sparse)
    assert np.median(np.abs(out - plane)) < 0.05


def test_bad_arguments():
    with pytest.raises(InputError, match="expected"):
        ip_basic(np.zeros(4))
    with pytest.raises(InputError, match="blur"):
        ip_basic(np.zeros((4, 4)), blur="box")
    with pytest.raises(InputError, match="max_depth"):
        ip_basic(np.zeros((4, 4)), max_depth=0)


def test_baselines_are_registered_like_matchers():
    plugins.reset()
    names = {r.name: r.distribution for r in plugins.list_baselines()}
    assert {"nearest", "linear", "ip_basic"} <= set(names) and names["ip_basic"] == "vpp4dc"
    sparse = np.zeros((20, 20), np.float32)
    sparse[::5, ::5] = 2.0
    for name in ("nearest", "linear", "ip_basic"):
        b = plugins.create_baseline(name)
        assert b.name == name
        assert np.allclose(b.complete(None, sparse), 2.0)
    assert "baselines" in plugins.report()
