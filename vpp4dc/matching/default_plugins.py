"""The core's own plugin: the OpenCV matchers (``sgm``, ``bm``), the three patterns and the baselines.

It is loaded like any third-party plugin, through the core distribution's own entry point:

```text
[project.entry-points.vpp4dc]
core = "vpp4dc.matching.default_plugins"
```

so ``vpp4dc plugins`` lists it as plugin ``core`` of distribution ``vpp4dc`` (in a source
checkout without installed metadata the registry registers this module directly).
"""

from __future__ import annotations

from typing import Any

from vpp4dc.completion.baselines import IPBasicBaseline, LinearBaseline, NearestBaseline
from vpp4dc.matching.hookspecs import Register, hookimpl
from vpp4dc.matching.opencv_matchers import BMMatcher, SGMMatcher
from vpp4dc.projection.pattern import AdaptivePattern, RandomPattern, RGBPattern


def _adaptive(*, values_from: str = "random", **options: Any) -> AdaptivePattern:
    """Adaptive patch (bilateral-style shape from the RGB image), random or RGB values."""
    if values_from not in ("random", "rgb"):
        raise ValueError(f"values_from: must be 'random' or 'rgb', got {values_from!r}")
    own = ("colour", "uniform") if values_from == "random" else ("grey", "uniform")
    inner_options = {k: options.pop(k) for k in own if k in options}
    inner = RandomPattern(**inner_options) if values_from == "random" else RGBPattern(**inner_options)
    return AdaptivePattern(values_from=inner, **options)


@hookimpl
def register_matchers(register: Register) -> None:
    """Register ``"sgm"`` ([`SGMMatcher`][vpp4dc.matching.opencv_matchers.SGMMatcher]) and ``"bm"`` ([`BMMatcher`][vpp4dc.matching.opencv_matchers.BMMatcher])."""
    register("sgm", SGMMatcher, description="OpenCV semi-global matching (StereoSGBM): robust default, CPU")
    register("bm", BMMatcher, description="OpenCV block matching (StereoBM) on grey: fast, needs dense texture, CPU")


@hookimpl
def register_patterns(register: Register) -> None:
    register("random", RandomPattern, description="random distinctive values from a seeded generator")
    register("rgb", RGBPattern, description="the image's own colours at each hint")
    register("adaptive", _adaptive, description="adaptive patch shaped by the image (paper: 5x5, sigma 1, t 0.001)")


@hookimpl
def register_baselines(register: Register) -> None:
    register("nearest", NearestBaseline, description="nearest-neighbour interpolation of the hints")
    register("linear", LinearBaseline, description="linear interpolation over the hints' Delaunay triangulation")
    register("ip_basic", IPBasicBaseline, description="IP-Basic (Ku et al. 2018), classical CPU completion")
