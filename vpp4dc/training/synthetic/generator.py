"""Random procedural scenes for training: RGB + metric depth, nothing to download.

[`generate_scene`][vpp4dc.training.synthetic.generator.generate_scene] draws, from a seeded ``numpy.random.Generator``, a pinhole camera and a
3-D scene (a back wall, often a ground plane and side walls, then boxes, spheres, slanted
rectangles and thin poles / bars at random depths, some very close to the camera so they
occlude large parts), gives every surface a random texture (smooth or sharp value noise,
stripes, checkers, flat colours) and a random directional light, and renders it with the
z-buffer of [`vpp4dc.training.synthetic.scene`][vpp4dc.training.synthetic.scene]. Same generator state, same frame.

[`write_cache`][vpp4dc.training.synthetic.generator.write_cache] / [`SceneCache`][vpp4dc.training.synthetic.generator.SceneCache] store frames as ``.npz`` files (to train from a
fixed set, or to save the generation time).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import attrs
import cv2
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import DataFileError, InputError, MissingFileError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.geometry.conversions import depth_to_disparity
from vpp4dc.training.synthetic.scene import (
    Box,
    Light,
    Plane,
    Primitive,
    Rectangle,
    Sphere,
    render,
    rotation,
)

__all__ = ["SceneCache", "SceneConfig", "SyntheticFrame", "generate_scene", "random_texture", "write_cache"]

#: Object kinds :func:`generate_scene` places (recorded per label in :attr:`SyntheticFrame.kinds`).
OBJECT_KINDS: tuple[str, ...] = ("box", "sphere", "rectangle", "pole", "bar")


@attrs.frozen(eq=False)
class SyntheticFrame:
    """One rendered frame.

    Attributes:
        image: ``(H, W, 3)`` uint8 RGB.
        depth: ``(H, W)`` float32 depth in metres, 0 where no surface (only with ``sky``).
        intrinsics: the camera (pixels).
        labels: ``(H, W)`` int16 index of the surface seen (into ``kinds``), -1 = none.
        kinds: kind of each surface: ``"wall"``, ``"ground"``, ``"side"`` or an object kind.
    """

    image: NDArray[np.uint8]
    depth: NDArray[np.float32]
    intrinsics: Intrinsics
    labels: NDArray[np.int16]
    kinds: tuple[str, ...]

    @property
    def valid(self) -> NDArray[np.bool_]:
        """``(H, W)`` pixels with depth."""
        return self.depth > 0

    def disparity(self, baseline: float) -> NDArray[np.float32]:
        """``(H, W)`` float32 disparity in px of a rig with ``baseline`` metres, 0 where invalid."""
        if not (baseline > 0 and np.isfinite(baseline)):
            raise InputError(f"baseline: must be a finite number of metres > 0, got {baseline!r}")
        return depth_to_disparity(self.depth, self.intrinsics.fx, baseline, dtype=np.float32).astype(np.float32, copy=False)


def _range(name: str):
    def check(instance: Any, attribute: attrs.Attribute, value: tuple[float, float]) -> None:
        lo, hi = value
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
            raise InputError(f"{name}: expected (low, high) with 0 < low <= high, got {value!r}")

    return check


def _pair(v: Any) -> tuple[float, float]:
    return (float(v[0]), float(v[1]))


@attrs.frozen
class SceneConfig:
    """Ranges of the random scene (defaults fit indoor to street scales).

    Attributes:
        focal: focal length as a multiple of the image width (``fx = focal · W``).
        far: depth of the back wall in metres (log-uniform).
        objects: number of objects (inclusive range).
        near_fraction: the nearest objects stand at this fraction of ``far`` (log-uniform).
        ground: probability of a ground plane.
        side_walls: probability of side walls / a ceiling (each).
        occluder: probability of an extra large object close to the camera.
        sky: probability that the back wall is left out (pixels seeing nothing: depth 0).
        flat_texture: probability that a surface is one flat colour (texture-less).
        noise: standard deviation of the sensor noise, grey levels (uniform in the range).
    """

    focal: tuple[float, float] = attrs.field(default=(0.6, 1.4), converter=_pair, validator=_range("focal"))
    far: tuple[float, float] = attrs.field(default=(4.0, 80.0), converter=_pair, validator=_range("far"))
    objects: tuple[int, int] = attrs.field(default=(3, 14), converter=lambda v: (int(v[0]), int(v[1])))
    near_fraction: tuple[float, float] = attrs.field(default=(0.08, 0.9), converter=_pair,
                                                    validator=_range("near_fraction"))
    ground: float = 0.7
    side_walls: float = 0.3
    occluder: float = 0.3
    sky: float = 0.0
    flat_texture: float = 0.12
    noise: tuple[float, float] = attrs.field(default=(0.0, 3.0), converter=_pair)

    def __attrs_post_init__(self) -> None:
        if not (0 <= self.objects[0] <= self.objects[1]):
            raise InputError(f"objects: expected (low, high) with 0 <= low <= high, got {self.objects!r}")
        for name in ("ground", "side_walls", "occluder", "sky", "flat_texture"):
            p = getattr(self, name)
            if not (0 <= p <= 1):
                raise InputError(f"{name}: a probability in [0, 1], got {p!r}")
        if not (0 <= self.noise[0] <= self.noise[1]):
            raise InputError(f"noise: expected (low, high) with 0 <= low <= high, got {self.noise!r}")


def random_texture(rng: np.random.Generator, size: int = 64, *, flat: bool = False) -> NDArray[np.float32]:
    """A random ``(size, size, 3)`` float32 RGB texture, 0..255, tileable enough for wrapping.

    Kinds: value noise of 1-3 octaves (smooth to sharp), stripes, checkers, or (``flat``) one
    colour; two random colours are mixed by the pattern.
    """
    c0 = rng.uniform(0, 255, 3).astype(np.float32)
    c1 = rng.uniform(0, 255, 3).astype(np.float32)
    if flat:
        return np.broadcast_to(c0, (size, size, 3)).astype(np.float32)
    kind = rng.integers(0, 4)
    if kind <= 1:  # value noise
        field = np.zeros((size, size), np.float32)
        amp = 1.0
        for _ in range(int(rng.integers(1, 4))):
            cells = int(rng.integers(2, size // 2 + 1))
            grid = rng.random((cells, cells)).astype(np.float32)
            grid = np.pad(grid, ((0, 1), (0, 1)), mode="wrap")  # wraps seamlessly
            up = cv2.resize(grid, (size + size // cells, size + size // cells), interpolation=cv2.INTER_LINEAR)
            field += amp * up[:size, :size]
            amp *= 0.5
        field -= field.min()
        field /= max(float(field.max()), 1e-6)
        if kind == 1:  # sharp: thresholded noise
            field = (field > rng.uniform(0.3, 0.7)).astype(np.float32)
        mix = field[:, :, None]
        rgb = c0 * (1 - mix) + c1 * mix
        if rng.random() < 0.5:  # per-channel independent grain
            rgb += rng.normal(0, rng.uniform(5, 30), (size, size, 3)).astype(np.float32)
        return np.clip(rgb, 0, 255).astype(np.float32)
    yy, xx = np.mgrid[0:size, 0:size]
    period = int(rng.choice([2, 4, 8, 16, 32]))
    if kind == 2:  # stripes (horizontal, vertical or both directions' product)
        axis = rng.integers(0, 2)
        mix = (((xx if axis else yy) // max(period // 2, 1)) % 2).astype(np.float32)
    else:  # checkers
        mix = (((xx // period) + (yy // period)) % 2).astype(np.float32)
    rgb = c0 * (1 - mix[:, :, None]) + c1 * mix[:, :, None]
    return np.clip(rgb, 0, 255).astype(np.float32)


def _ray_point(k: Intrinsics, u: float, v: float, z: float) -> NDArray[np.float64]:
    return np.array([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z])


def _random_rotation(rng: np.random.Generator, spread: float = np.pi) -> NDArray[np.float64]:
    return rotation(rng.uniform(-spread, spread), rng.uniform(-spread, spread), rng.uniform(-spread, spread))


@attrs.define(eq=False)
class _SceneBuilder:
    """The surfaces of a scene being drawn, with their textures; every draw comes from ``rng``."""

    rng: np.random.Generator
    cfg: SceneConfig
    texture_size: int
    prims: list[Primitive] = attrs.Factory(list)
    kinds: list[str] = attrs.Factory(list)
    textures: list[NDArray[np.float32]] = attrs.Factory(list)
    scales: list[float] = attrs.Factory(list)

    def add_texture(self, extent: float) -> int:
        """Draw a texture for a surface of ``extent`` metres; its index."""
        rng = self.rng
        self.textures.append(random_texture(rng, self.texture_size, flat=bool(rng.random() < self.cfg.flat_texture)))
        # texels per metre: the texture repeats every 0.1 to 2 surface extents
        self.scales.append(self.texture_size / (extent * float(np.exp(rng.uniform(np.log(0.1), np.log(2.0))))))
        return len(self.textures) - 1

    def add(self, prim: Primitive, kind: str) -> None:
        self.prims.append(prim)
        self.kinds.append(kind)


def _add_background(scene: _SceneBuilder, k: Intrinsics, far: float, shape: tuple[int, int]) -> None:
    """The far wall, the ground, the side walls and the ceiling (each drawn with its probability)."""
    rng, cfg = scene.rng, scene.cfg
    h, w = shape
    # the half extents of the view at the far depth
    half_w = far * max(k.cx, w - 1 - k.cx) / k.fx
    half_h = far * max(k.cy, h - 1 - k.cy) / k.fy
    if rng.random() >= cfg.sky:
        n = rotation(rng.uniform(-0.5, 0.5), rng.uniform(-0.4, 0.4), 0.0) @ np.array([0.0, 0.0, -1.0])
        scene.add(Plane(point=(0.0, 0.0, far), normal=n, texture=scene.add_texture(far)), "wall")
    cam_height = far * float(rng.uniform(0.03, 0.25))
    if rng.random() < cfg.ground:
        n = rotation(0.0, rng.uniform(-0.12, 0.12), rng.uniform(-0.1, 0.1)) @ np.array([0.0, -1.0, 0.0])
        scene.add(Plane(point=(0.0, cam_height, 0.0), normal=n, texture=scene.add_texture(far / 4)), "ground")
    for side in (-1.0, 1.0, 0.0):
        if rng.random() < cfg.side_walls:
            if side == 0.0:  # ceiling
                n = rotation(0.0, rng.uniform(-0.1, 0.1), 0.0) @ np.array([0.0, 1.0, 0.0])
                pt = (0.0, -half_h * float(rng.uniform(0.3, 1.0)), 0.0)
            else:
                n = rotation(rng.uniform(-0.3, 0.3), 0.0, 0.0) @ np.array([-side, 0.0, 0.0])
                pt = (side * half_w * float(rng.uniform(0.3, 1.0)), 0.0, 0.0)
            scene.add(Plane(point=pt, normal=n, texture=scene.add_texture(far / 4)), "side")


def _add_objects(scene: _SceneBuilder, k: Intrinsics, far: float, shape: tuple[int, int]) -> None:
    """The objects between the camera and the background, and possibly one large near occluder."""
    rng, cfg = scene.rng, scene.cfg
    h, w = shape
    n_obj = int(rng.integers(cfg.objects[0], cfg.objects[1] + 1))
    extra = int(rng.random() < cfg.occluder)
    lo_z, hi_z = np.log(cfg.near_fraction[0] * far), np.log(cfg.near_fraction[1] * far)
    for i in range(n_obj + extra):
        occluder = i == n_obj
        z = float(np.exp(rng.uniform(lo_z, hi_z))) if not occluder else float(rng.uniform(0.03, 0.12) * far)
        u = float(rng.uniform(-0.1, 1.1) * w)
        v = float(rng.uniform(-0.1, 1.1) * h)
        c = _ray_point(k, u, v, z)
        view = z * w / k.fx  # width of the view at depth z, metres
        size = view * float(np.exp(rng.uniform(np.log(0.04), np.log(0.4)))) * (2.5 if occluder else 1.0)
        kind = OBJECT_KINDS[int(rng.choice(len(OBJECT_KINDS), p=[0.35, 0.2, 0.25, 0.1, 0.1]))]
        tex = scene.add_texture(size)
        scene.add(_object(rng, kind, c, size, tex), kind)


def _object(rng: np.random.Generator, kind: str, c: NDArray[np.float64], size: float, tex: int) -> Primitive:
    """One object of ``kind`` (one of `OBJECT_KINDS`) of ``size`` metres centred at ``c``."""
    if kind == "box":
        half = size / 2 * rng.uniform(0.3, 1.0, 3)
        return Box(center=c, rotation=_random_rotation(rng), half_size=half, texture=tex)
    if kind == "sphere":
        return Sphere(center=c, radius=size / 2, texture=tex)
    if kind == "rectangle":  # slanted planar patch, up to ~75 degrees from frontal
        rot = rotation(rng.uniform(-1.3, 1.3), rng.uniform(-1.3, 1.3), rng.uniform(-np.pi, np.pi))
        return Rectangle(center=c, rotation=rot, half_size=(size / 2 * rng.uniform(0.4, 1.0),
                                                            size / 2 * rng.uniform(0.4, 1.0)), texture=tex)
    # thin structures: poles (vertical) and bars (any direction), 1-4 % of their length
    length = size * float(rng.uniform(2.0, 5.0))
    thick = length * float(rng.uniform(0.01, 0.04)) / 2
    rot = (rotation(rng.uniform(-0.2, 0.2), 0.0, rng.uniform(-0.15, 0.15)) if kind == "pole"
           else _random_rotation(rng))
    return Box(center=c, rotation=rot, half_size=(thick, length / 2, thick), texture=tex)


def generate_scene(
    rng: np.random.Generator,
    height: int,
    width: int,
    *,
    config: SceneConfig | None = None,
    texture_size: int = 64,
) -> SyntheticFrame:
    """Draw and render one random scene.

    Args:
        rng: the seeded generator (every random choice comes from it, so the same state
            gives the same frame).
        height: image height in pixels (>= 8).
        width: image width in pixels (>= 8).
        config: the ranges (default [`SceneConfig`][vpp4dc.training.synthetic.generator.SceneConfig]).
        texture_size: side of each surface's texture in texels.

    Returns:
        A [`SyntheticFrame`][vpp4dc.training.synthetic.generator.SyntheticFrame]: ``image`` uint8 ``(H, W, 3)``, ``depth`` float32 metres
        (``> 0`` and finite wherever a surface is seen), the intrinsics and the labels.
    """
    if not isinstance(rng, np.random.Generator):
        raise InputError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    if not (isinstance(height, (int, np.integer)) and isinstance(width, (int, np.integer))) or height < 8 or width < 8:
        raise InputError(f"height and width: integers >= 8, got {height!r} x {width!r}")
    cfg = SceneConfig() if config is None else config
    h, w = int(height), int(width)
    f = float(rng.uniform(*cfg.focal)) * w
    k = Intrinsics(fx=f, fy=f * float(rng.uniform(0.97, 1.03)),
                   cx=(w - 1) / 2 + float(rng.uniform(-0.05, 0.05)) * w,
                   cy=(h - 1) / 2 + float(rng.uniform(-0.05, 0.05)) * h)
    far = float(np.exp(rng.uniform(np.log(cfg.far[0]), np.log(cfg.far[1]))))
    scene = _SceneBuilder(rng, cfg, texture_size)
    _add_background(scene, k, far, (h, w))
    _add_objects(scene, k, far, (h, w))
    prims, kinds, textures, scales = scene.prims, scene.kinds, scene.textures, scene.scales

    light = Light(direction=(rng.uniform(-1, 1), rng.uniform(0.2, 1.0), rng.uniform(0.2, 1.0)),
                  ambient=float(rng.uniform(0.2, 0.6)), diffuse=float(rng.uniform(0.4, 0.9)))
    sky = rng.uniform(100, 255, 3)
    sky_colour = (float(sky[0]), float(sky[1]), float(sky[2]))
    out = render(prims, k, h, w, textures=textures, texture_scale=scales, light=light, background=sky_colour)
    image = out.image
    sigma = float(rng.uniform(*cfg.noise))
    if sigma > 0:
        noisy = image.astype(np.float32) + rng.normal(0.0, sigma, image.shape).astype(np.float32)
        image = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return SyntheticFrame(image=image, depth=out.depth, intrinsics=k, labels=out.labels, kinds=tuple(kinds))


# --------------------------------------------------------------------------- cache on disk


def _frame_path(folder: Path, index: int) -> Path:
    return folder / f"scene_{index:06d}.npz"


def write_cache(
    folder: str | os.PathLike[str],
    count: int,
    *,
    seed: int,
    height: int,
    width: int,
    config: SceneConfig | None = None,
    start: int = 0,
) -> list[Path]:
    """Render ``count`` frames into ``folder/scene_NNNNNN.npz`` (frame ``i`` from seed ``(seed, i)``).

    Each file holds ``image`` (uint8 H×W×3), ``depth`` (float32 m), ``K`` (3×3 float64) and
    ``labels`` (int16). Existing files are kept (so an interrupted cache resumes).
    """
    if count < 0 or start < 0:
        raise InputError(f"count and start: integers >= 0, got {count!r}, {start!r}")
    root = Path(os.fspath(folder))
    root.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(start, start + count):
        p = _frame_path(root, i)
        if not p.is_file():
            frame = generate_scene(np.random.default_rng([seed, i]), height, width, config=config)
            tmp = p.with_suffix(".tmp.npz")
            np.savez(tmp, image=frame.image, depth=frame.depth, K=frame.intrinsics.matrix, labels=frame.labels)
            os.replace(tmp, p)
        paths.append(p)
    return paths


@attrs.define
class SceneCache:
    """The frames [`write_cache`][vpp4dc.training.synthetic.generator.write_cache] wrote: ``len(cache)``, ``cache[i]`` -> [`SyntheticFrame`][vpp4dc.training.synthetic.generator.SyntheticFrame]."""

    root: Path = attrs.field(converter=lambda p: Path(os.fspath(p)))
    _files: list[Path] = attrs.field(factory=list, init=False, repr=False)

    def __attrs_post_init__(self) -> None:
        if not self.root.is_dir():
            raise MissingFileError(f"{self.root}: scene cache folder does not exist")
        self._files = sorted(self.root.glob("scene_*.npz"))
        self._files = [p for p in self._files if not p.name.endswith(".tmp.npz")]
        if not self._files:
            raise DataFileError(f"{self.root}: no scene_*.npz frames (write them with write_cache)")

    @staticmethod
    def looks_like(root: Path) -> bool:
        return root.is_dir() and any(root.glob("scene_*.npz"))

    def __len__(self) -> int:
        return len(self._files)

    def __getitem__(self, index: int) -> SyntheticFrame:
        p = self._files[index]
        try:
            with np.load(p) as z:
                image, depth, kmat, labels = z["image"], z["depth"], z["K"], z["labels"]
        except (OSError, KeyError, ValueError) as exc:
            raise DataFileError(f"{p}: not a scene cache frame (image, depth, K, labels): {exc}") from None
        if image.shape[:2] != depth.shape or image.ndim != 3:
            raise DataFileError(f"{p}: image {image.shape} and depth {depth.shape} do not match")
        return SyntheticFrame(image=image, depth=depth.astype(np.float32), intrinsics=Intrinsics.from_matrix(kmat),
                              labels=labels.astype(np.int16), kinds=())
