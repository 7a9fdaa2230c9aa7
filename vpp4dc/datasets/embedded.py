"""The embedded default sample: Middlebury 2014 Motorcycle (quarter size), as shipped by scikit-image.

scikit-image's ``skimage.data.stereo_motorcycle`` carries the left/right images and the
ground-truth disparity, with the calibration of the quarter-size images in its docstring:
focal 994.978 px, principal point (311.193, 254.877), doffs 31.086 px, baseline 193.001 mm.
Metric ground-truth depth is ``z = f · B / (d + doffs)``. Install it with ``vpp4dc[demo]``.
"""

from __future__ import annotations

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.datasets.hint_sampling import HintSampling, sample_random_hints
from vpp4dc.errors import VPP4DCError
from vpp4dc.geometry.camera import Intrinsics

MOTORCYCLE_FOCAL = 994.978
MOTORCYCLE_CX = 311.193
MOTORCYCLE_CY = 254.877
MOTORCYCLE_DOFFS = 31.086
MOTORCYCLE_BASELINE = 0.193001


@attrs.frozen(eq=False)
class Sample:
    """One frame for completion and evaluation.

    Attributes:
        name: the sample's name.
        image: ``(H, W, 3)`` uint8 RGB.
        sparse_depth: ``(H, W)`` float32 metres, 0 = no hint.
        gt_depth: ``(H, W)`` float32 metres, 0 = no ground truth.
        intrinsics: the camera.
        baseline: a suggested virtual baseline in metres.
        sampling: how the hints were drawn from the ground truth (None for real sparse input).
    """

    name: str
    image: NDArray[np.uint8]
    sparse_depth: NDArray[np.float32]
    gt_depth: NDArray[np.float32]
    intrinsics: Intrinsics
    baseline: float
    sampling: HintSampling | None = None


def motorcycle(*, density: float = 0.05, count: int | None = None, seed: int = 0) -> Sample:
    """Middlebury 2014 Motorcycle at quarter size (741×500), hints sampled from its ground truth.

    Args:
        density: fraction of ground-truth pixels used as hints (ignored when ``count`` is given).
        count: number of hints.
        seed: seed for the hint sampling.

    Raises:
        VPP4DCError: scikit-image is not installed (``pip install 'vpp4dc[demo]'``).
    """
    try:
        from skimage import data as skdata
    except ImportError as exc:
        raise VPP4DCError(
            "the default sample ships with scikit-image: pip install 'vpp4dc[demo]' (or scikit-image)"
        ) from exc
    left, _right, disp = skdata.stereo_motorcycle()
    d = np.asarray(disp, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    gt = np.zeros(d.shape, dtype=np.float32)
    gt[valid] = (MOTORCYCLE_FOCAL * MOTORCYCLE_BASELINE / (d[valid] + MOTORCYCLE_DOFFS)).astype(np.float32)
    if count is not None:
        sparse, sampling = sample_random_hints(gt, count=count, seed=seed)
    else:
        sparse, sampling = sample_random_hints(gt, density=density, seed=seed)
    return Sample(
        name="middlebury2014-motorcycle-quarter",
        image=np.ascontiguousarray(left, dtype=np.uint8),
        sparse_depth=sparse,
        gt_depth=gt,
        intrinsics=Intrinsics(fx=MOTORCYCLE_FOCAL, fy=MOTORCYCLE_FOCAL, cx=MOTORCYCLE_CX, cy=MOTORCYCLE_CY),
        baseline=MOTORCYCLE_BASELINE,
        sampling=sampling,
    )
