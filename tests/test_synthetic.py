"""The procedural scene generator and its z-buffer renderer (vpp4dc.training.synthetic)."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.errors import DataFileError, InputError, MissingFileError
from vpp4dc.training.synthetic import (
    Box,
    Plane,
    Rectangle,
    SceneCache,
    SceneConfig,
    Sphere,
    generate_scene,
    render,
    rotation,
    write_cache,
)

K = Intrinsics(fx=60.0, fy=60.0, cx=31.5, cy=23.5)
H, W = 48, 64


def test_no_torch_import():
    assert "vpp4dc.training.synthetic" in sys.modules or generate_scene  # imported above
    import subprocess

    code = "import sys, vpp4dc.training.synthetic; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(8, 40), w=st.integers(8, 56))
def test_depth_positive_and_finite_where_valid(seed, h, w):
    f = generate_scene(np.random.default_rng(seed), h, w)
    assert f.image.shape == (h, w, 3) and f.image.dtype == np.uint8
    assert f.depth.shape == (h, w) and f.depth.dtype == np.float32
    seen = f.labels >= 0
    assert np.array_equal(seen, f.depth > 0)
    assert np.isfinite(f.depth).all() and (f.depth[seen] > 0).all()
    assert f.labels.max() < len(f.kinds)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_same_seed_same_frame_other_seed_other_frame(seed):
    a = generate_scene(np.random.default_rng(seed), 24, 32)
    b = generate_scene(np.random.default_rng(seed), 24, 32)
    c = generate_scene(np.random.default_rng(seed + 1), 24, 32)
    assert np.array_equal(a.image, b.image) and np.array_equal(a.depth, b.depth)
    assert a.intrinsics == b.intrinsics and a.kinds == b.kinds
    assert not (np.array_equal(a.image, c.image) and np.array_equal(a.depth, c.depth))


def test_frontal_plane_depth_is_exact():
    out = render([Plane(point=(0, 0, 5.0), normal=(0, 0, -1))], K, H, W)
    assert np.allclose(out.depth, 5.0, rtol=0, atol=1e-6) and (out.labels == 0).all()


def test_slanted_plane_depth_follows_the_plane_equation():
    n = np.array([0.3, -0.2, -1.0])
    n /= np.linalg.norm(n)
    p = np.array([0.0, 0.0, 4.0])
    out = render([Plane(point=p, normal=n)], K, H, W)
    v, u = np.mgrid[0:H, 0:W]
    rx, ry = (u - K.cx) / K.fx, (v - K.cy) / K.fy
    z = (n @ p) / (n[0] * rx + n[1] * ry + n[2])
    assert np.allclose(out.depth, z, rtol=1e-5)


def test_sphere_centre_pixel_depth_is_centre_minus_radius():
    out = render([Sphere(center=(0.0, 0.0, 3.0), radius=0.5)], Intrinsics(60, 60, 32, 24), H, W)
    assert out.depth[24, 32] == pytest.approx(2.5, abs=1e-6)
    assert out.labels[0, 0] == -1 and out.depth[0, 0] == 0  # nothing seen in the corner


def test_box_in_front_occludes_the_plane():
    wall = Plane(point=(0, 0, 6.0), normal=(0, 0, -1), texture=0)
    box = Box(center=(0.0, 0.0, 3.0), rotation=np.eye(3), half_size=(0.5, 0.5, 0.5), texture=0)
    for order in ([wall, box], [box, wall]):  # the z-buffer does not depend on the drawing order
        out = render(order, K, H, W)
        box_label = order.index(box)
        front = out.labels == box_label
        # the front face at z = 2.5 spans |x| <= 0.5 -> |u - cx| <= fx * 0.5 / 2.5 = 12 px
        v, u = np.mgrid[0:H, 0:W]
        inside = (np.abs(u - K.cx) < 11.5) & (np.abs(v - K.cy) < 11.5)
        assert front[inside].all()
        assert np.allclose(out.depth[inside], 2.5, atol=1e-6)
        assert np.allclose(out.depth[~front], 6.0, atol=1e-6)
        assert (out.depth[front] < 6.0).all()


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_zbuffer_keeps_the_nearest_of_every_primitive(seed):
    """The composite depth is, at every pixel, the minimum of each primitive rendered alone."""
    g = np.random.default_rng(seed)
    prims = [Plane(point=(0, 0, g.uniform(5, 9)), normal=(g.uniform(-0.3, 0.3), g.uniform(-0.3, 0.3), -1))]
    for _ in range(4):
        c = (g.uniform(-1, 1), g.uniform(-1, 1), g.uniform(1.5, 5))
        kind = g.integers(0, 3)
        if kind == 0:
            prims.append(Sphere(center=c, radius=g.uniform(0.1, 0.8)))
        elif kind == 1:
            prims.append(Box(center=c, rotation=rotation(*g.uniform(-3, 3, 3)), half_size=g.uniform(0.05, 0.6, 3)))
        else:
            prims.append(Rectangle(center=c, rotation=rotation(*g.uniform(-1.2, 1.2, 3)),
                                   half_size=g.uniform(0.1, 0.8, 2)))
    out = render(prims, K, H, W)
    alone = np.stack([np.where(d > 0, d, np.inf) for d in (render([p], K, H, W).depth for p in prims)])
    assert np.array_equal(np.where(out.depth > 0, out.depth, np.inf), alone.min(axis=0))
    hit = out.labels >= 0
    assert np.array_equal(out.labels[hit], alone.argmin(axis=0)[hit])


def test_config_ranges_are_used():
    cfg = SceneConfig(far=(10.0, 10.0), objects=(0, 0), ground=0.0, side_walls=0.0, occluder=0.0)
    f = generate_scene(np.random.default_rng(3), 32, 32, config=cfg)
    assert f.kinds == ("wall",) and f.depth.min() < 10.0 < f.depth.max() + 1e-6  # the wall passes (0, 0, far)
    sky = generate_scene(np.random.default_rng(3), 32, 32, config=SceneConfig(sky=1.0, objects=(0, 0), ground=0.0,
                                                                               side_walls=0.0, occluder=0.0))
    assert (sky.depth == 0).all() and (sky.labels == -1).all()


def test_disparity_of_a_frame():
    f = generate_scene(np.random.default_rng(0), 24, 32)
    d = f.disparity(0.5)
    v = f.depth > 0
    assert np.allclose(d[v], 0.5 * f.intrinsics.fx / f.depth[v], rtol=1e-6)
    with pytest.raises(InputError, match="baseline"):
        f.disparity(0.0)


def test_bad_arguments_are_named():
    with pytest.raises(InputError, match="rng"):
        generate_scene(0, 24, 32)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="height and width"):
        generate_scene(np.random.default_rng(0), 4, 32)
    with pytest.raises(InputError, match="far"):
        SceneConfig(far=(5.0, 1.0))
    with pytest.raises(InputError, match="radius"):
        Sphere(center=(0, 0, 1), radius=0)
    with pytest.raises(InputError, match="texture"):
        render([Plane(point=(0, 0, 1), normal=(0, 0, -1), texture=3)], K, H, W)


def test_cache_round_trip(tmp_path):
    paths = write_cache(tmp_path / "c", 3, seed=7, height=24, width=32)
    assert [p.name for p in paths] == ["scene_000000.npz", "scene_000001.npz", "scene_000002.npz"]
    cache = SceneCache(tmp_path / "c")
    assert len(cache) == 3
    direct = generate_scene(np.random.default_rng([7, 1]), 24, 32)
    got = cache[1]
    assert np.array_equal(got.image, direct.image) and np.array_equal(got.depth, direct.depth)
    assert got.intrinsics == direct.intrinsics
    with pytest.raises(MissingFileError):
        SceneCache(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataFileError, match="no scene"):
        SceneCache(tmp_path / "empty")
