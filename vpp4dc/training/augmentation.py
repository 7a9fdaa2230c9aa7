"""VPP augmentation for training stereo networks as depth completion (numpy only, no torch).

From an RGB image and a dense ground-truth *reference disparity* (a stereo set's disparity, or
``fx / depth`` for a depth map: the disparity of a 1 m baseline) [`VPPAugmentation`][vpp4dc.training.augmentation.VPPAugmentation] draws,
with a seeded ``numpy.random.Generator``, one training sample the way the VPP pipeline will
see a real frame:

1. a random crop;
2. a random **virtual baseline**: the reference disparity is scaled so that its 95th
   percentile lands at a random fraction of the crop width;
3. sparse **hints** from the scaled ground truth: uniformly random pixels at a log-uniform
   density, or LiDAR-like **scan lines** ([`vpp4dc.datasets.hint_sampling.sample_scanline_hints`][vpp4dc.datasets.hint_sampling.sample_scanline_hints]) with
   random line count, jitter, dead beams, dropped returns and column step;
4. **hint noise** (relative Gaussian) and **outliers** (a fraction of the hints moved farther,
   as LiDAR points seen through a foreground, or to a random value of the hints' range);
5. a random **pattern**: random values (grey or colour, per pixel or per patch) at a random
   patch size, plain or adaptive ([`vpp4dc.projection.pattern.AdaptivePattern`][vpp4dc.projection.pattern.AdaptivePattern]);
6. the virtual pair from [`vpp4dc.projection.projector.VirtualPatternProjector`][vpp4dc.projection.projector.VirtualPatternProjector] (``pad=False``, so
   the pair keeps the crop's size; hints whose match would fall left of the image are not
   painted, as in the official VPP code);
7. the **interpolated hints** (nearest or linear, [`vpp4dc.completion.baselines`][vpp4dc.completion.baselines]), the initial
   disparity of design 2.

[`ProceduralSource`][vpp4dc.training.augmentation.ProceduralSource], [`SceneCacheSource`][vpp4dc.training.augmentation.SceneCacheSource] and [`StereoSource`][vpp4dc.training.augmentation.StereoSource] supply the
frames; each takes the index and the generator of the sample, so a sample depends only on
``(seed, index)`` (no state shared between DataLoader workers).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation
from vpp4dc.datasets.hint_sampling import sample_random_hints, sample_scanline_hints
from vpp4dc.errors import InputError
from vpp4dc.geometry.conversions import depth_to_disparity
from vpp4dc.geometry.hints import Hints
from vpp4dc.projection.pattern import AdaptivePattern, Pattern, RandomPattern
from vpp4dc.projection.projector import VirtualPatternProjector

__all__ = [
    "ProceduralSource",
    "SceneCacheSource",
    "StereoSource",
    "TrainingSample",
    "TrainingSource",
    "VPPAugmentation",
    "sample_rng",
]

F32 = NDArray[np.float32]


def sample_rng(seed: int, index: int, stream: int = 0) -> np.random.Generator:
    """The generator of sample ``index`` of ``stream`` (0 = training, 1 = validation, ...)."""
    return np.random.default_rng([int(seed), int(stream), int(index)])


@attrs.frozen(eq=False)
class TrainingSample:
    """One augmented sample (arrays ``(H, W)`` or ``(H, W, 3)``, canonical right-hand rig).

    Attributes:
        left: float32 0..255 reference view of the virtual pair.
        right: float32 0..255 target view.
        context: float32 0..255 the real RGB crop (the network's context image).
        hints: float32 hint disparity in px as given to the projector (noise and outliers
            included), 0 = no hint.
        init: float32 interpolation of ``hints`` (nearest or linear), px, dense.
        disparity: float32 ground-truth disparity of the virtual rig, px, 0 = unknown.
        valid: bool, pixels whose ground truth is used by the loss.
        info: what was drawn (density, pattern, patch size, scale, ...), plain values.
    """

    left: F32
    right: F32
    context: F32
    hints: F32
    init: F32
    disparity: F32
    valid: NDArray[np.bool_]
    info: dict[str, Any]


def _range(lo_ok: float, hi_ok: float, name: str):
    def check(instance: Any, attribute: attrs.Attribute, value: tuple[float, float]) -> None:
        lo, hi = value
        if not (np.isfinite(lo) and np.isfinite(hi) and lo_ok <= lo <= hi <= hi_ok):
            raise InputError(f"{name}: expected (low, high) with {lo_ok:g} <= low <= high <= {hi_ok:g}, got {value!r}")

    return check


def _pair(v: Any) -> tuple[float, float]:
    return (float(v[0]), float(v[1]))


def _prob(instance: Any, attribute: attrs.Attribute, value: float) -> None:
    if not (0 <= value <= 1):
        raise InputError(f"{attribute.name}: a probability in [0, 1], got {value!r}")


def _crop(value: Any) -> tuple[int, int] | None:
    if value is None:
        return None
    h, w = int(value[0]), int(value[1])
    if h < 8 or w < 8:
        raise InputError(f"crop: (height, width) of at least 8 px each, got {value!r}")
    return (h, w)


@attrs.frozen
class VPPAugmentation:
    """The random recipe (see the module documentation for each step).

    Attributes:
        crop: ``(height, width)`` of the random crop, or None to keep the frame's size.
        density: range of the fraction of valid pixels kept as random hints (log-uniform).
        scanlines: probability of LiDAR-like scan-line hints instead of random ones.
        lines: range of the number of scan lines (inclusive).
        disparity_fraction: the 95th percentile of the ground-truth disparity lands at this
            fraction of the crop width (uniform): the random virtual baseline.
        patch_sizes: patch sizes to draw from (uniformly).
        adaptive: probability of the adaptive pattern (else the plain square patch).
        colour: probability of RGB pattern values (else grey).
        uniform: probability of one value per patch (else one per pixel).
        noise: range of the relative standard deviation of the hint noise.
        outliers: range of the fraction of hints made outliers.
        init: ``"nearest"`` or ``"linear"`` interpolation of the hints for ``init``, or
            ``"mixed"``: either, with probability ½ each, per sample.
        max_disparity: ground truth above this fraction of the crop width is not used by
            the loss (unmatchable in the crop).
    """

    crop: tuple[int, int] | None = attrs.field(default=None, converter=_crop)
    density: tuple[float, float] = attrs.field(default=(0.001, 0.2), converter=_pair,
                                               validator=_range(1e-6, 1.0, "density"))
    scanlines: float = attrs.field(default=0.3, validator=_prob)
    lines: tuple[int, int] = attrs.field(default=(16, 96), converter=lambda v: (int(v[0]), int(v[1])))
    disparity_fraction: tuple[float, float] = attrs.field(default=(0.03, 0.25), converter=_pair,
                                                          validator=_range(1e-4, 1.0, "disparity_fraction"))
    patch_sizes: tuple[int, ...] = attrs.field(default=(1, 3, 5, 7), converter=lambda v: tuple(int(x) for x in v))
    adaptive: float = attrs.field(default=0.5, validator=_prob)
    colour: float = attrs.field(default=0.5, validator=_prob)
    uniform: float = attrs.field(default=0.2, validator=_prob)
    noise: tuple[float, float] = attrs.field(default=(0.0, 0.02), converter=_pair, validator=_range(0.0, 1.0, "noise"))
    outliers: tuple[float, float] = attrs.field(default=(0.0, 0.05), converter=_pair,
                                                validator=_range(0.0, 1.0, "outliers"))
    init: str = "nearest"
    max_disparity: float = 1.0

    def __attrs_post_init__(self) -> None:
        if not (1 <= self.lines[0] <= self.lines[1]):
            raise InputError(f"lines: expected (low, high) with 1 <= low <= high, got {self.lines!r}")
        if not self.patch_sizes or any(p not in (1, 3, 5, 7, 9) for p in self.patch_sizes):
            raise InputError(f"patch_sizes: values among 1, 3, 5, 7, 9, got {self.patch_sizes!r}")
        if self.init not in ("nearest", "linear", "mixed"):
            raise InputError(f"init: 'nearest', 'linear' or 'mixed', got {self.init!r}")
        if not self.max_disparity > 0:
            raise InputError(f"max_disparity: a fraction of the width > 0, got {self.max_disparity!r}")

    # -- steps
    def _hints(self, rng: np.random.Generator, gt: F32) -> tuple[F32, dict[str, Any]]:
        seed = int(rng.integers(0, 2**31 - 1))
        if rng.random() < self.scanlines:
            lines = int(rng.integers(self.lines[0], self.lines[1] + 1))
            opts = dict(lines=lines, jitter=float(rng.uniform(0, 0.5)), line_dropout=float(rng.uniform(0, 0.2)),
                        point_dropout=float(rng.uniform(0, 0.3)), column_step=int(rng.integers(1, 4)))
            sparse, rec = sample_scanline_hints(gt, seed=seed, **opts)  # type: ignore[arg-type]
            info: dict[str, Any] = {"sampling": "scanlines", **opts}
            if rec.count > 0:
                return sparse, {**info, "hints": rec.count}
        lo, hi = np.log(self.density[0]), np.log(self.density[1])
        density = float(np.exp(rng.uniform(lo, hi)))
        sparse, rec = sample_random_hints(gt, density=density, seed=seed)
        return sparse, {"sampling": "random", "density": density, "hints": rec.count}

    def _corrupt(self, rng: np.random.Generator, sparse: F32) -> tuple[F32, dict[str, Any]]:
        ys, xs = np.nonzero(sparse)
        vals = sparse[ys, xs].astype(np.float64)
        sigma = float(rng.uniform(*self.noise))
        if sigma > 0:
            vals = vals * (1.0 + rng.normal(0.0, sigma, vals.size))
        frac = float(rng.uniform(*self.outliers))
        n_out = int(round(frac * vals.size))
        if n_out:
            pick = rng.choice(vals.size, n_out, replace=False)
            farther = rng.random(n_out) < 0.5
            lo, hi = float(vals.min()), float(vals.max())
            vals[pick] = np.where(farther, vals[pick] * rng.uniform(0.3, 0.9, n_out), rng.uniform(lo, hi, n_out))
        vals = np.maximum(vals, 1e-3)
        out = np.zeros_like(sparse)
        out[ys, xs] = vals.astype(np.float32)
        return out, {"noise": sigma, "outliers": n_out}

    def _pattern(self, rng: np.random.Generator) -> tuple[Pattern, dict[str, Any]]:
        ps = int(self.patch_sizes[int(rng.integers(0, len(self.patch_sizes)))])
        values = RandomPattern(patch_size=ps, colour=bool(rng.random() < self.colour),
                               uniform=bool(rng.random() < self.uniform))
        if rng.random() < self.adaptive:
            pattern: Pattern = AdaptivePattern(patch_size=ps, values_from=values)
        else:
            pattern = values
        return pattern, {"pattern": type(pattern).__name__, "patch_size": ps, "colour": values.colour,
                         "uniform": values.uniform}

    def __call__(self, rng: np.random.Generator, image: NDArray[Any], disparity: NDArray[Any]) -> TrainingSample:
        """One sample from ``image`` ``(H, W, 3)`` (uint8 or float 0..255) and the reference
        ``disparity`` ``(H, W)`` px (0 / NaN / inf = unknown)."""
        img = np.asarray(image)
        ref = np.asarray(disparity, dtype=np.float32)
        if img.ndim != 3 or img.shape[2] != 3:
            raise InputError(f"image: expected (H, W, 3), got shape {img.shape}")
        if ref.shape != img.shape[:2]:
            raise InputError(f"disparity {ref.shape} and image {img.shape[:2]} differ in shape")
        h, w = ref.shape
        ch, cw = self.crop if self.crop is not None else (h, w)
        if ch > h or cw > w:
            raise InputError(f"crop {ch}x{cw} (HxW) is larger than the frame {h}x{w}")
        y0 = int(rng.integers(0, h - ch + 1))
        x0 = int(rng.integers(0, w - cw + 1))
        img = img[y0 : y0 + ch, x0 : x0 + cw].astype(np.float32)
        ref = ref[y0 : y0 + ch, x0 : x0 + cw]
        ok = np.isfinite(ref) & (ref > 0)
        if not ok.any():
            raise InputError("disparity: the crop has no valid ground-truth pixel")
        target = float(rng.uniform(*self.disparity_fraction)) * cw
        scale = target / float(np.percentile(ref[ok], 95))
        gt = np.where(ok, ref * np.float32(scale), np.float32(0)).astype(np.float32)

        sparse, info = self._hints(rng, gt)
        sparse, more = self._corrupt(rng, sparse)
        info.update(more)
        pattern, more = self._pattern(rng)
        info.update(more)
        pair = VirtualPatternProjector(pad=False).project(Hints.from_disparity_map(sparse), pattern, img, rng)
        left, right = pair.left, pair.right
        if left.shape[2] == 1:
            left, right = np.repeat(left, 3, axis=2), np.repeat(right, 3, axis=2)
        kind = self.init if self.init != "mixed" else ("nearest" if rng.random() < 0.5 else "linear")
        interp = nearest_interpolation if kind == "nearest" else linear_interpolation
        init = interp(sparse)
        info["init"] = kind
        valid = ok & (gt < self.max_disparity * cw)
        info.update(scale=scale, crop=(y0, x0))
        return TrainingSample(
            left=np.ascontiguousarray(left, dtype=np.float32),
            right=np.ascontiguousarray(right, dtype=np.float32),
            context=np.ascontiguousarray(img),
            hints=sparse,
            init=init.astype(np.float32),
            disparity=gt,
            valid=valid,
            info=info,
        )


# --------------------------------------------------------------------------- frame sources


@runtime_checkable
class TrainingSource(Protocol):
    """Gives ``(image (H, W, 3) uint8, reference disparity (H, W) float32)`` for a sample index."""

    def frame(self, rng: np.random.Generator, index: int) -> tuple[NDArray[np.uint8], F32]: ...


def _fx_over_depth(depth: F32, fx: float) -> F32:
    """``(H, W)`` float32 reference disparity ``fx / depth`` (a 1 m baseline), 0 where the depth is invalid."""
    return depth_to_disparity(depth, fx, 1.0, dtype=np.float32).astype(np.float32, copy=False)


@attrs.frozen
class ProceduralSource:
    """A new random scene per sample ([`vpp4dc.training.synthetic.generate_scene`][vpp4dc.training.synthetic.generator.generate_scene]), ``height × width``."""

    height: int
    width: int
    config: Any = None  # vpp4dc.training.synthetic.SceneConfig

    def frame(self, rng: np.random.Generator, index: int) -> tuple[NDArray[np.uint8], F32]:
        from vpp4dc.training.synthetic import generate_scene

        f = generate_scene(rng, self.height, self.width, config=self.config)
        return f.image, _fx_over_depth(f.depth, f.intrinsics.fx)


@attrs.frozen
class SceneCacheSource:
    """Frames of a [`vpp4dc.training.synthetic.SceneCache`][vpp4dc.training.synthetic.generator.SceneCache] folder, drawn at random per sample."""

    cache: Any  # vpp4dc.training.synthetic.SceneCache

    def frame(self, rng: np.random.Generator, index: int) -> tuple[NDArray[np.uint8], F32]:
        f = self.cache[int(rng.integers(0, len(self.cache)))]
        return f.image, _fx_over_depth(f.depth, f.intrinsics.fx)


@attrs.frozen
class StereoSource:
    """Frames of a stereo set ([`vpp4dc.training.stereo_datasets`][vpp4dc.training.stereo_datasets]), drawn at random per sample,
    optionally flipped upside down (a valid stereo pair still)."""

    dataset: Any  # vpp4dc.training.stereo_datasets.StereoDataset
    vertical_flip: float = 0.0

    def frame(self, rng: np.random.Generator, index: int) -> tuple[NDArray[np.uint8], F32]:
        f = self.dataset[int(rng.integers(0, len(self.dataset)))]
        img, disp = f.left, f.disparity
        if rng.random() < self.vertical_flip:
            img, disp = img[::-1], disp[::-1]
        return np.ascontiguousarray(img), np.ascontiguousarray(disp)
