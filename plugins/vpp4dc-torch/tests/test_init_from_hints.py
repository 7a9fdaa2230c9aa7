"""RAFT-Stereo started from the interpolated hints (design 2) through the pipeline and the kit."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")

from vpp4dc_torch.raft_stereo import RAFTStereo  # noqa: E402

from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation  # noqa: E402
from vpp4dc.geometry.camera import Intrinsics  # noqa: E402
from vpp4dc.errors import InputError, PluginError  # noqa: E402
from vpp4dc.projection.pattern import RandomPattern  # noqa: E402
from vpp4dc.completion.pipeline import Pipeline, hint_map  # noqa: E402
from vpp4dc.matching.registry import create_matcher  # noqa: E402
from vpp4dc.geometry.rig import VirtualRig  # noqa: E402
from vpp4dc.testing import check_matcher, virtual_plane_scene  # noqa: E402


@pytest.fixture(scope="module")
def still_weights(tmp_path_factory) -> str:
    """A tiny context-variant network whose flow head is zero: it returns its start unchanged
    (up to the convex upsampling), so the output shows what the matcher started from."""
    torch.manual_seed(0)
    net = RAFTStereo("tiny")
    with torch.no_grad():
        net.update_block.flow_head.conv2.weight.zero_()
        net.update_block.flow_head.conv2.bias.zero_()
    path = tmp_path_factory.mktemp("w") / "tiny_still.pt"
    torch.save(net.state_dict(), path)
    return str(path)


def _matcher(weights: str, **options):
    return create_matcher("raft-stereo", weights=weights, config="tiny", context_variant=True, iters=2,
                          device="cpu", **options)


def test_pipeline_hands_the_hints_to_a_matcher_that_uses_them(still_weights):
    h, w = 64, 96
    depth, disp = virtual_plane_scene((h, w), seed=3)
    rig = VirtualRig(Intrinsics.from_focal(100.0, w, h), baseline=1.0)  # bf = 100
    image = np.random.default_rng(0).integers(0, 256, (h, w, 3)).astype(np.uint8)
    m = _matcher(still_weights, init_from_hints=True)
    assert m.info.uses_hints and not _matcher(still_weights).info.uses_hints
    out = Pipeline(rig=rig, matcher=m, pattern=RandomPattern(), fill_holes=False).complete(image, depth)
    start = nearest_interpolation(np.where(depth > 0, 100.0 / np.maximum(depth, 1e-6), 0).astype(np.float32))
    inner = (slice(8, -8), slice(8, -8))
    assert np.nanmedian(np.abs(out.disparity[inner] - start[inner])) < 0.5
    assert np.nanmedian(np.abs(out.disparity[inner] - disp[inner])) < 1.0
    # without the hints the same network stays at zero (no positive disparity anywhere)
    zero = Pipeline(rig=rig, matcher=_matcher(still_weights), pattern=RandomPattern(), fill_holes=False)
    with pytest.raises(PluginError, match="gave no usable disparity"):  # issue 16: all 0 is an error now
        zero.complete(image, depth)


def test_hint_map_is_aligned_with_the_padded_reference_view():
    depth, _ = virtual_plane_scene((40, 60), seed=1)
    rig = VirtualRig(Intrinsics.from_focal(100.0, 60, 40), baseline=1.0)
    pipe = Pipeline(rig=rig, matcher=create_matcher("sgm", num_disparities=32), pattern=RandomPattern(patch_size=1))
    pair = pipe.project(None, depth)
    hints = pipe.hints_from_depth(depth)
    m = hint_map(pair, hints)
    assert m.shape == pair.padded_shape
    assert np.array_equal(np.isfinite(m), pair.left_mask)  # 1x1 patches: exactly the painted pixels
    np.testing.assert_allclose(pair.crop(m)[depth > 0], 100.0 / depth[depth > 0], rtol=1e-6)


def test_missing_hints_and_bad_options_are_errors(still_weights):
    m = _matcher(still_weights, init_from_hints=True)
    img = np.zeros((32, 64, 3), np.float32)
    with pytest.raises(InputError, match="needs the hints"):
        m.compute(img, img, context=img)
    with pytest.raises(InputError, match="hints .* do not match"):
        m.compute(img, img, context=img, hints=np.zeros((10, 10), np.float32))
    with pytest.raises(InputError, match="init must be 'nearest' or 'linear'"):
        _matcher(still_weights, init_from_hints=True, init="cubic")
    empty = m.compute(img, img, context=img, hints=np.full((32, 64), np.nan, np.float32))
    assert not (empty > 0.5).any()  # no hint: the start is zero


def test_the_kit_passes_with_hints(still_weights):
    results = check_matcher("raft-stereo", options={"weights": still_weights, "config": "tiny", "context_variant": True,
                                                    "iters": 2, "device": "cpu", "init_from_hints": True},
                            on_fail="return")
    failed = {r.check: r.message for r in results if r.status == "fail"}
    assert not failed, failed
    assert {r.check for r in results if r.status == "pass"} >= {"constant_shift", "virtual_pattern_plane"}


@pytest.mark.parametrize("config", ["fast-residual", "fast-residual-pooled"])
def test_the_residual_head_keeps_the_full_resolution_start_where_the_refinement_adds_nothing(config: str) -> None:
    """``fast-residual``: the output is the full-resolution start plus the upsampled correction,
    so with a flow head that predicts no motion the start comes back exactly (``fast``, same
    weights, can only return its 1/8-resolution average, convexly upsampled)."""
    import torch

    from vpp4dc_torch.raft_stereo import RAFTStereo

    torch.manual_seed(0)
    residual = RAFTStereo(config).eval()
    plain = RAFTStereo("fast").eval()
    plain.load_state_dict(residual.state_dict())
    for model in (residual, plain):
        head = model.update_block.flow_head.conv2
        torch.nn.init.zeros_(head.weight)
        torch.nn.init.zeros_(head.bias)
    left, right = torch.rand(1, 3, 64, 96) * 2 - 1, torch.rand(1, 3, 64, 96) * 2 - 1
    yy, xx = torch.meshgrid(torch.arange(64.0), torch.arange(96.0), indexing="ij")
    start = (5 + 3 * torch.sin(xx / 3) + (yy > 30) * 4.0)[None, None]  # detail finer than 8 px
    with torch.no_grad():
        _, up_res = residual(left, right, iters=3, init_disparity=start)
        _, up_plain = plain(left, right, iters=3, init_disparity=start)
    torch.testing.assert_close(-up_res, start, atol=1e-5, rtol=0)
    assert (-up_plain - start).abs().mean() > 0.5  # the plain head loses the fine detail


def test_the_pooled_config_runs_v1s_encoders_as_trained_on_the_half_size_images() -> None:
    """``fast-residual-pooled`` has exactly the tensors of v1's ``small`` (but the 1/8 mask head)
    and its encoders compute what ``small``'s compute on the pair average-pooled to half size:
    a 1/8 grid whose features mean what they were trained for."""
    import torch
    import torch.nn.functional as F

    from vpp4dc_torch.raft_stereo import RAFTStereo

    torch.manual_seed(0)
    v1 = RAFTStereo("small").eval()
    pooled = RAFTStereo("fast-residual-pooled").eval()
    a, b = v1.state_dict(), pooled.state_dict()
    differ = sorted(k for k in a if k not in b or a[k].shape != b[k].shape)
    assert differ == ["update_block.mask.2.bias", "update_block.mask.2.weight"], differ
    assert sorted(b) == sorted(a)
    pooled.load_state_dict({k: (a[k] if a[k].shape == b[k].shape else b[k]) for k in b})
    left, right, ctx = (torch.rand(1, 3, 64, 96) * 2 - 1 for _ in range(3))
    rec: dict[str, torch.Tensor] = {}
    with torch.no_grad():
        _, up = pooled(left, right, iters=2, context=ctx, record=rec, init_disparity=torch.full((1, 1, 64, 96), 3.0))
        want = v1.fnet(F.avg_pool2d(torch.cat([left, right]), 2))[:1]
        want_ctx = v1.cnet.heads(v1.cnet.trunk(F.avg_pool2d(ctx, 2)), 2)
    assert up.shape == (1, 1, 64, 96)
    assert rec["fnet_left"].shape == (1, 128, 8, 12)  # the 1/8 grid
    torch.testing.assert_close(rec["fnet_left"], want)
    torch.testing.assert_close(rec["cnet_outputs08_0"], want_ctx[0][0])


@pytest.fixture(scope="module")
def wild_weights(tmp_path_factory) -> str:
    """A tiny context-variant network whose flow head makes large moves (random, scaled up)."""
    torch.manual_seed(1)
    net = RAFTStereo("tiny")
    with torch.no_grad():
        net.update_block.flow_head.conv2.weight.mul_(50.0)
        net.update_block.flow_head.conv2.bias.fill_(-2.0)
    path = tmp_path_factory.mktemp("w") / "tiny_wild.pt"
    torch.save(net.state_dict(), path)
    return str(path)


def test_max_correction_keeps_the_output_within_its_fraction_of_the_start(wild_weights):
    """``max_correction=0.5``: every output pixel lies within 0.5x-1.5x the interpolated hints,
    where the unbounded network (same weights) leaves that band; inside the band nothing changes."""
    rng = np.random.default_rng(0)
    h, w = 64, 96
    img = rng.uniform(0, 255, (h, w, 3)).astype(np.float32)
    hints = np.full((h, w), np.nan, np.float32)
    ys, xs = rng.integers(0, h, 300), rng.integers(0, w, 300)
    hints[ys, xs] = rng.uniform(2.0, 20.0, 300).astype(np.float32)
    free = _matcher(wild_weights, init_from_hints=True, init="linear")
    bound = _matcher(wild_weights, init_from_hints=True, init="linear", max_correction=0.5)
    start = linear_interpolation(np.nan_to_num(hints, nan=0.0))  # the matcher's start (init='linear')
    d_free = free.compute(img, img, context=img, hints=hints)
    d_bound = bound.compute(img, img, context=img, hints=hints)
    ok = start > 0
    outside = ok & ((d_free < 0.5 * start - 1e-4) | (d_free > 1.5 * start + 1e-4) | np.isnan(d_free))
    assert outside.mean() > 0.05  # the unbounded network leaves the band on this frame
    assert np.all(d_bound[ok] >= 0.5 * start[ok] - 1e-4) and np.all(d_bound[ok] <= 1.5 * start[ok] + 1e-4)
    inside = ok & ~outside
    np.testing.assert_allclose(d_bound[inside], d_free[inside], atol=1e-4)
    assert "within 0.5" in bound.info.description


@pytest.mark.parametrize("bad", [0, -0.5, float("nan"), float("inf"), True, "0.5"])
def test_max_correction_must_be_a_positive_fraction(still_weights, bad):
    with pytest.raises(InputError, match="max_correction must be a number > 0"):
        _matcher(still_weights, init_from_hints=True, max_correction=bad)


def test_max_correction_needs_a_start(still_weights):
    with pytest.raises(InputError, match="needs init_from_hints=True"):
        _matcher(still_weights, max_correction=0.5)
