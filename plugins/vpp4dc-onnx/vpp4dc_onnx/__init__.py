"""ONNX Runtime stereo matcher for vpp4dc (a plugin distribution: ``vpp4dc-onnx``).

Registers ``onnx``: ``create_matcher("onnx", model="model.onnx")`` runs any stereo model
described by a [`vpp4dc.matching.model_description.ModelDescription`][vpp4dc.matching.model_description.ModelDescription] (beside the model as
``model.json`` or in its metadata), or the network shipped inside this distribution by name:
``create_matcher("onnx", model="vpp-synth")`` ([`vpp4dc_onnx.shipped`][vpp4dc_onnx.shipped]). onnxruntime is
imported when the matcher is created, and torch never is.
"""

from __future__ import annotations

from typing import Any

import vpp4dc

__version__ = "0.1.0"


def _onnx(**options: Any) -> Any:
    """Any stereo ONNX model with a vpp4dc model description; needs model=FILE or model=vpp-synth (shipped)."""
    from .matcher import ONNXMatcher

    return ONNXMatcher(**options)


@vpp4dc.hookimpl
def register_matchers(register: Any) -> None:
    register("onnx", _onnx)
