"""vpp4dc: depth completion as virtual stereo (VPP4DC, Bartolomei et al., 3DV 2024).

The public API, one import away:

```python
from vpp4dc import Pipeline, VirtualRig, Intrinsics, AdaptivePattern, create_matcher
```

The subpackages follow the data, one way: ``geometry`` (cameras, rig, hints, conversions) ->
``projection`` (patterns, projector) -> ``matching`` (protocol, registry) -> ``completion``
(pipeline, fusion, baselines) -> ``evaluation`` and ``runs``; ``datasets`` and ``io`` read
inputs, ``training`` makes training samples, ``testing`` is the matchers' conformance kit.
See ``docs/architecture.md``.
"""

from __future__ import annotations

__version__ = "0.1.0"

from vpp4dc import compat as _compat

_compat.install()

from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation  # noqa: E402
from vpp4dc.completion.fusion import Fusion  # noqa: E402
from vpp4dc.completion.methods import MethodSpec, build_method  # noqa: E402
from vpp4dc.completion.pipeline import Completion, Pipeline  # noqa: E402
from vpp4dc.errors import (  # noqa: E402
    DataFileError,
    InputError,
    MissingFileError,
    OutputError,
    PluginError,
    UnknownNameError,
    UnknownOptionError,
    VPP4DCError,
)
from vpp4dc.completion.ensemble import Ensemble  # noqa: E402
from vpp4dc.evaluation.metrics import depth_metrics  # noqa: E402
from vpp4dc.geometry.camera import Extrinsics, Intrinsics  # noqa: E402
from vpp4dc.geometry.conversions import depth_to_disparity, disparity_to_depth  # noqa: E402
from vpp4dc.geometry.hints import Hints  # noqa: E402
from vpp4dc.geometry.rig import VirtualRig  # noqa: E402
from vpp4dc.io import read_depth, read_image, read_intrinsics, write_depth, write_intrinsics  # noqa: E402
from vpp4dc.matching.hookspecs import hookimpl  # noqa: E402
from vpp4dc.matching.matcher import BatchStereoMatcher, MatcherInfo, StereoMatcher  # noqa: E402
from vpp4dc.matching.registry import (  # noqa: E402
    create_baseline,
    create_matcher,
    create_pattern,
    list_baselines,
    list_matchers,
    list_patterns,
)
from vpp4dc.pointcloud import read_ply, write_ply  # noqa: E402
from vpp4dc.projection.pattern import AdaptivePattern, Pattern, RandomPattern, RGBPattern  # noqa: E402
from vpp4dc.projection.projector import VirtualPair, VirtualPatternProjector  # noqa: E402

__all__ = [
    "AdaptivePattern",
    "BatchStereoMatcher",
    "Completion",
    "DataFileError",
    "Ensemble",
    "Extrinsics",
    "Fusion",
    "Hints",
    "InputError",
    "Intrinsics",
    "MatcherInfo",
    "MethodSpec",
    "MissingFileError",
    "OutputError",
    "Pattern",
    "Pipeline",
    "PluginError",
    "RGBPattern",
    "RandomPattern",
    "StereoMatcher",
    "UnknownNameError",
    "UnknownOptionError",
    "VPP4DCError",
    "VirtualPair",
    "VirtualPatternProjector",
    "VirtualRig",
    "__version__",
    "build_method",
    "create_baseline",
    "create_matcher",
    "create_pattern",
    "depth_metrics",
    "depth_to_disparity",
    "disparity_to_depth",
    "hookimpl",
    "linear_interpolation",
    "list_baselines",
    "list_matchers",
    "list_patterns",
    "nearest_interpolation",
    "read_depth",
    "read_image",
    "read_intrinsics",
    "read_ply",
    "write_depth",
    "write_intrinsics",
    "write_ply",
]
