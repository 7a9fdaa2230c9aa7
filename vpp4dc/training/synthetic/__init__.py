"""Procedural training data the project owns: random 3-D scenes rendered to RGB + depth.

```pycon
>>> import numpy as np
>>> from vpp4dc.training.synthetic import generate_scene
>>> frame = generate_scene(np.random.default_rng(0), 240, 320)
>>> frame.image.shape, frame.depth.dtype
((240, 320, 3), dtype('float32'))

```

numpy + OpenCV only (no torch). See ``docs/training.md``.
"""

from __future__ import annotations

from vpp4dc.training.synthetic.generator import (
    OBJECT_KINDS,
    SceneCache,
    SceneConfig,
    SyntheticFrame,
    generate_scene,
    random_texture,
    write_cache,
)
from vpp4dc.training.synthetic.scene import (
    Box,
    Hit,
    Light,
    Plane,
    Primitive,
    Rectangle,
    Rendering,
    Sphere,
    render,
    rotation,
)

__all__ = [
    "OBJECT_KINDS",
    "Box",
    "Hit",
    "Light",
    "Plane",
    "Primitive",
    "Rectangle",
    "Rendering",
    "SceneCache",
    "SceneConfig",
    "Sphere",
    "SyntheticFrame",
    "generate_scene",
    "random_texture",
    "render",
    "rotation",
    "write_cache",
]
