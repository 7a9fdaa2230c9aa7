"""The batched torch projector against the CPU projector (same options, same seeds)."""

from __future__ import annotations

import numpy as np
import pytest
from vpp4dc_torch.projection import TorchProjector

from vpp4dc.errors import InputError
from vpp4dc.geometry.hints import Hints
from vpp4dc.projection.pattern import AdaptivePattern, RandomPattern, RGBPattern
from vpp4dc.projection.projector import VirtualPatternProjector

PATTERNS = {
    "random5": RandomPattern(),
    "random3-grey-uniform": RandomPattern(patch_size=3, colour=False, uniform=True),
    "rgb5": RGBPattern(),
    "rgb3-grey": RGBPattern(patch_size=3, grey=True),
    "adaptive5": AdaptivePattern(sigma_i=12.0),
    "adaptive7-rgb": AdaptivePattern(patch_size=7, sigma_i=30.0, values_from=RGBPattern()),
}
OPTIONS = {
    "defaults": {},
    "no-pad": {"pad": False},
    "no-splat": {"splat": False},
    "no-occlusion": {"occlusion": False},
    "fill-margin": {"fill": 90.0, "occlusion_margin": 0.0},
}


def _frame(seed: int, h: int = 40, w: int = 64, density: float = 0.15, dmax: float = 30.0) -> tuple[Hints, np.ndarray]:
    g = np.random.default_rng(seed)
    d_map = np.where(g.random((h, w)) < density, g.uniform(0.5, dmax, (h, w)), 0.0)
    d_map[g.random((h, w)) < 0.02] = 7.0  # some integer disparities (beta = 0)
    image = g.integers(0, 256, (h, w, 3)).astype(np.float32)
    return Hints.from_disparity_map(d_map), image


def _assert_same(batched, cpu, shift: int, exact: bool) -> None:
    for name in ("left", "right", "right_coverage", "left_mask", "occluded"):
        a, b = getattr(batched, name), getattr(cpu, name)
        if shift:
            fill_cols, a = a[:, :shift], a[:, shift:]
            if name in ("left_mask", "occluded"):
                assert not fill_cols.any(), name
        assert a.shape == b.shape and a.dtype == b.dtype, name
        if exact or a.dtype == np.bool_:
            assert np.array_equal(a.view(np.uint8), b.view(np.uint8)), name
        else:
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-4, err_msg=name)


@pytest.mark.parametrize("options", list(OPTIONS), ids=list(OPTIONS))
@pytest.mark.parametrize("pattern", list(PATTERNS), ids=list(PATTERNS))
def test_batch_of_one_is_bit_identical_to_the_cpu_projector(pattern, options):
    pat, opt = PATTERNS[pattern], OPTIONS[options]
    cpu = VirtualPatternProjector(backend="numpy", **opt)  # the same order of the float64 sums
    tp = TorchProjector(projector=cpu)
    for seed in (0, 1):
        hints, image = _frame(seed)
        ref = cpu.project(hints, pat, image, np.random.default_rng(seed), divisor=8)
        out = tp.project_batch([hints], pat, [image], [np.random.default_rng(seed)], divisor=8).pairs()[0]
        assert (out.pad_left, out.pad_bottom) == (ref.pad_left, ref.pad_bottom)
        _assert_same(out, ref, 0, exact=True)
        if opt.get("occlusion", True):
            assert ref.occluded.any()


@pytest.mark.parametrize("pattern", ["random5", "adaptive5", "rgb5"])
def test_batch_equals_each_frame_projected_alone(pattern):
    pat = PATTERNS[pattern]
    cpu = VirtualPatternProjector(backend="numpy")
    frames = [_frame(s, density=dens, dmax=dm) for s, dens, dm in ((3, 0.15, 30), (4, 0.05, 12), (5, 0.25, 45), (6, 0.1, 30))]
    batch = TorchProjector(projector=cpu).project_batch(
        [f[0] for f in frames], pat, [f[1] for f in frames], [np.random.default_rng(10 + i) for i in range(4)],
        divisor=4).pairs()
    pads = set()
    for i, (hints, image) in enumerate(frames):
        ref = cpu.project(hints, pat, image, np.random.default_rng(10 + i), divisor=4)
        shift = batch[i].pad_left - ref.pad_left
        pads.add(ref.pad_left)
        assert shift >= 0
        _assert_same(batch[i], ref, shift, exact=shift == 0)
    assert len(pads) > 1  # the frames really needed different paddings


def test_bad_batches_are_refused():
    hints, image = _frame(0)
    other, image2 = _frame(1, h=30)
    tp = TorchProjector()
    with pytest.raises(InputError, match="same shape|shape"):
        tp.project_batch([hints, other], RandomPattern(), [image, image2], [np.random.default_rng(0)] * 2)
    with pytest.raises(InputError, match="as many"):
        tp.project_batch([hints], RandomPattern(), [image, image], [np.random.default_rng(0)])

    class Striped:
        patch_size, channels = 3, 1

    with pytest.raises(InputError, match="not supported"):
        tp.project_batch([hints], Striped(), [image], [np.random.default_rng(0)])
