"""Small real stereo models written directly in ONNX (no torch): winner-take-all SAD matching.

For each disparity d < D the right view is shifted right by d (zeros enter on the left), the
absolute difference is averaged over channels and a 5x5 window, and the disparity of least
cost wins. Variants exercise every field of the model description: layout, colour, sign and
scale of the output, static sizes, fixed batch, a context input.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

onnx = pytest.importorskip("onnx", reason="the onnx package (vpp4dc-onnx[testing]) builds the test models")
from onnx import TensorProto, helper  # noqa: E402


def build_sad_model(
    path: Path,
    *,
    max_disp: int = 24,
    layout: str = "NCHW",
    channels: int = 3,
    output_factor: float = 1.0,
    size: tuple[int, int] | None = None,
    batch: int | None = None,
    context: bool = False,
    names: tuple[str, str, str] = ("left", "right", "disparity"),
    description: dict[str, Any] | None = None,
    sidecar: bool = True,
) -> Path:
    """Write the SAD model to ``path`` (and its description to ``path.with_suffix('.json')``).

    ``output_factor`` multiplies the disparity inside the graph (e.g. -2 for a flow-style,
    half-pixel-unit output); the description written beside it undoes it.
    """
    left_name, right_name, out_name = names
    h, w = size if size is not None else ("height", "width")
    n = batch if batch is not None else "batch"
    shape = [n, channels, h, w] if layout == "NCHW" else [n, h, w, channels]
    inputs = [helper.make_tensor_value_info(left_name, TensorProto.FLOAT, shape),
              helper.make_tensor_value_info(right_name, TensorProto.FLOAT, shape)]
    nodes = []
    left, right = left_name, right_name
    if layout == "NHWC":
        nodes += [helper.make_node("Transpose", [left_name], ["l_nchw"], perm=[0, 3, 1, 2]),
                  helper.make_node("Transpose", [right_name], ["r_nchw"], perm=[0, 3, 1, 2])]
        left, right = "l_nchw", "r_nchw"
    inits = [helper.make_tensor("axis3", TensorProto.INT64, [1], [3]),
             helper.make_tensor("zero", TensorProto.INT64, [1], [0]),
             helper.make_tensor("factor", TensorProto.FLOAT, [], [output_factor])]
    costs = []
    for d in range(max_disp):
        shifted = right
        if d:
            inits += [helper.make_tensor(f"pads{d}", TensorProto.INT64, [8], [0, 0, 0, d, 0, 0, 0, 0]),
                      helper.make_tensor(f"end{d}", TensorProto.INT64, [1], [-d])]
            nodes += [helper.make_node("Pad", [right, f"pads{d}"], [f"padded{d}"]),
                      helper.make_node("Slice", [f"padded{d}", "zero", f"end{d}", "axis3"], [f"shifted{d}"])]
            shifted = f"shifted{d}"
        nodes += [helper.make_node("Sub", [left, shifted], [f"diff{d}"]),
                  helper.make_node("Abs", [f"diff{d}"], [f"abs{d}"]),
                  helper.make_node("ReduceMean", [f"abs{d}"], [f"mean{d}"], axes=[1], keepdims=1),
                  helper.make_node("AveragePool", [f"mean{d}"], [f"cost{d}"], kernel_shape=[5, 5], pads=[2, 2, 2, 2])]
        costs.append(f"cost{d}")
    nodes += [helper.make_node("Concat", costs, ["volume"], axis=1),
              helper.make_node("ArgMin", ["volume"], ["best"], axis=1, keepdims=1),
              helper.make_node("Cast", ["best"], ["best_f"], to=TensorProto.FLOAT),
              helper.make_node("Mul", ["best_f", "factor"], [out_name if not context else "raw"])]
    if context:
        inputs.append(helper.make_tensor_value_info("context", TensorProto.FLOAT, shape))
        # the context must not change the disparity here: add 0 * (its mean), so the input is used
        inits.append(helper.make_tensor("nothing", TensorProto.FLOAT, [], [0.0]))
        nodes += [helper.make_node("ReduceMean", ["context"], ["ctx_mean"], keepdims=0),
                  helper.make_node("Mul", ["ctx_mean", "nothing"], ["ctx_zero"]),
                  helper.make_node("Add", ["raw", "ctx_zero"], [out_name])]
    out_shape = [n, 1, h, w]
    graph = helper.make_graph(nodes, "sad_stereo", inputs,
                              [helper.make_tensor_value_info(out_name, TensorProto.FLOAT, out_shape)], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="vpp4dc-tests")
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    desc = dict(name=f"sad-{max_disp}", left=left_name, right=right_name, output=out_name,
                context="context" if context else None, layout=layout,
                color="grey" if channels == 1 else "rgb",
                disparity_sign=-1 if output_factor < 0 else 1, disparity_scale=1.0 / abs(output_factor),
                divisor=1, dynamic=size is None, height=None if size is None else size[0],
                width=None if size is None else size[1], max_disparity=float(max_disp - 1))
    desc.update(description or {})
    if sidecar:
        path.with_suffix(".json").write_text(json.dumps(desc, indent=2))
    return path


def shifted_pair(h: int, w: int, shift: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A random texture (left) and the right view, where left pixel x appears at x - shift."""
    g = np.random.default_rng(seed)
    wide = g.uniform(0, 255, (h, w + shift, 3)).astype(np.float32)
    return np.ascontiguousarray(wide[:, :w]), np.ascontiguousarray(wide[:, shift:shift + w])
