"""Inputs and geometry: cameras, the virtual rig, hints, depth <-> disparity and point projection.

``camera`` ([`Intrinsics`][vpp4dc.geometry.camera.Intrinsics], [`Extrinsics`][vpp4dc.geometry.camera.Extrinsics]), ``rig`` ([`VirtualRig`][vpp4dc.geometry.rig.VirtualRig]),
``hints`` ([`Hints`][vpp4dc.geometry.hints.Hints]), ``conversions`` (depth <-> disparity, projection of 3-D points).
The conversions are re-exported here, where they lived before the subpackages.
"""

from vpp4dc.geometry.conversions import (
    depth_to_disparity,
    describe_projection,
    disparity_to_depth,
    filter_occluded_points,
    project_points,
)

__all__ = ["depth_to_disparity", "describe_projection", "disparity_to_depth", "filter_occluded_points",
           "project_points"]
