"""The sample type yielded by every dataset reader: a [`Sample`][vpp4dc.datasets.embedded.Sample] plus provenance."""

from __future__ import annotations

from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.datasets.embedded import Sample

__all__ = ["DatasetSample"]


@attrs.frozen(eq=False)
class DatasetSample(Sample):
    """A [`Sample`][vpp4dc.datasets.embedded.Sample] read from a dataset folder (usable wherever a Sample is).

    The inherited fields keep their meaning: ``image`` uint8 ``(H, W, 3)`` RGB, ``sparse_depth``
    and ``gt_depth`` float32 metres (0 = none), ``intrinsics`` of the (cropped / resized) image,
    ``baseline`` a suggested virtual baseline in metres, ``sampling`` the record of how the hints
    were drawn (None when they are a real sensor's sparse input).

    Attributes:
        kind: the reader that produced it (one of `vpp4dc.datasets.DATASET_KINDS`).
        source: the frame's folder (or file) on disk.
        metric: False when the depth is *not* metric because the dataset publishes no
            calibration (Middlebury 2001/2003/2005/2006): ``gt_depth`` then comes from a
            nominal rig, described in ``rig_note``; compare results in disparity.
        gt_disparity: float32 ``(H, W)`` ground-truth disparity in pixels of the dataset's
            real stereo rig (0 = none), for stereo datasets; None otherwise.
        rig_note: one line for reports about the rig behind ``gt_depth`` (e.g. "nominal rig
            f = 384 px, B = 0.1 m, doffs = 0: not metric, compare in disparity"); "" for
            ordinary metric datasets.
        masks: named boolean ``(H, W)`` evaluation masks shipped with the dataset (Middlebury
            ``nonocc``, ``all``, ``disc``), True = evaluated.
        right_image: the right view uint8 ``(H, W, 3)`` of a stereo dataset, else None.
        info: free-form provenance: the crop applied, where the hints came from, the hold-out
            split, ... (plain Python values).
    """

    kind: str = ""
    source: str = ""
    metric: bool = True
    gt_disparity: NDArray[np.float32] | None = None
    rig_note: str = ""
    masks: dict[str, NDArray[np.bool_]] = attrs.field(factory=dict)
    right_image: NDArray[np.uint8] | None = None
    info: dict[str, Any] = attrs.field(factory=dict)
