"""The shipped networks (``model="vpp-synth"``, ``"vpp-synth-v2"``), the hints input and the session options; no torch."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnx", reason="the onnx package (vpp4dc-onnx[testing]) builds the test models")
import onnx  # noqa: E402
from onnx import TensorProto, helper  # noqa: E402
from vpp4dc_onnx import shipped  # noqa: E402
from vpp4dc.validation import process_cpus  # noqa: E402
from vpp4dc_onnx.matcher import session_options  # noqa: E402

from vpp4dc.completion.baselines import nearest_interpolation  # noqa: E402
from vpp4dc.errors import InputError, PluginError  # noqa: E402
from vpp4dc.io import file_sha256, write_text  # noqa: E402
from vpp4dc.matching.model_description import ModelDescription  # noqa: E402
from vpp4dc.matching.registry import create_matcher  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
TORCH_CARD = REPO / "plugins" / "vpp4dc-torch" / "vpp4dc_torch" / "weights" / "raft-stereo-small-vpp-synth.md"
PRETRAINED = REPO / "plugins" / "vpp4dc-torch" / "vpp4dc_torch" / "pretrained.py"


def _hint_echo_model(path: Path, *, hints_init: str | None = "nearest", layout: str = "NCHW") -> Path:
    """A model whose disparity output is its hints input (left/right/context read, then ignored)."""
    img = ["batch", 3, "height", "width"] if layout == "NCHW" else ["batch", "height", "width", 3]
    hint = ["batch", 1, "height", "width"] if layout == "NCHW" else ["batch", "height", "width", 1]
    names = ["left", "right", "context"]
    inputs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, img) for n in names]
    inputs.append(helper.make_tensor_value_info("hints", TensorProto.FLOAT, hint))
    nodes = [helper.make_node("ReduceMean", [n], [f"{n}_m"], keepdims=0) for n in names]
    nodes += [helper.make_node("Sum", [f"{n}_m" for n in names], ["s"]),
              helper.make_node("Mul", ["s", "zero"], ["z"]),
              helper.make_node("Add", ["hints", "z"], ["out"])]
    if layout == "NHWC":
        nodes.append(helper.make_node("Transpose", ["out"], ["disparity"], perm=[0, 3, 1, 2]))
    else:
        nodes.append(helper.make_node("Identity", ["out"], ["disparity"]))
    out = helper.make_tensor_value_info("disparity", TensorProto.FLOAT, ["batch", 1, "height", "width"])
    graph = helper.make_graph(nodes, "echo", inputs, [out], [helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.save(model, str(path))
    desc = ModelDescription(name="echo", context="context", hints="hints", hints_init=hints_init, layout=layout,
                            divisor=8, pad_mode="zeros")
    write_text(path.with_suffix(".json"), desc.to_json())
    return path


def _sparse(h: int, w: int, seed: int = 0) -> np.ndarray:
    g = np.random.default_rng(seed)
    hints = np.full((h, w), np.nan, np.float32)
    mask = g.random((h, w)) < 0.05
    hints[mask] = g.uniform(2, 30, int(mask.sum())).astype(np.float32)
    return hints


@pytest.mark.parametrize("layout", ["NCHW", "NHWC"])
def test_hints_reach_the_graph_interpolated_as_described(tmp_path, layout):
    m = create_matcher("onnx", model=str(_hint_echo_model(tmp_path / "e.onnx", layout=layout)))
    assert m.info.uses_hints and m.info.uses_context
    h, w = 30, 45  # padded to 32 x 48 inside, cropped back
    hints = _sparse(h, w)
    hints[0, 0] = 0.0  # 0 is "no hint", as NaN
    rgb = np.zeros((h, w, 3), np.float32)
    out = m.compute(rgb, rgb, context=rgb, hints=hints)
    expected = nearest_interpolation(np.where(np.isfinite(hints) & (hints > 0), hints, 0).astype(np.float32))
    np.testing.assert_array_equal(out, expected)
    # no hint at all: the start is zero everywhere (as the torch matcher's)
    np.testing.assert_array_equal(m.compute(rgb, rgb, context=rgb, hints=np.full((h, w), np.nan, np.float32)),
                                  np.zeros((h, w), np.float32))
    with pytest.raises(InputError, match=r"reads the hints map .*uses_hints.*pass hints="):
        m.compute(rgb, rgb, context=rgb)


def test_raw_hints_without_interpolation(tmp_path):
    m = create_matcher("onnx", model=str(_hint_echo_model(tmp_path / "raw.onnx", hints_init=None)),
                       self_check=False)  # an echo, not a stereo model
    hints = _sparse(16, 24, seed=1)
    rgb = np.zeros((16, 24, 3), np.float32)
    out = m.compute(rgb, rgb, context=rgb, hints=hints)
    # zeros (no hint) become NaN in the output contract; hints pass unchanged
    valid = np.isfinite(hints)
    np.testing.assert_array_equal(out[valid], hints[valid])
    assert not np.any(out[~valid] > 0)


def test_description_hints_fields_are_validated():
    with pytest.raises(InputError, match="hints_init='nearest' needs a hints input"):
        ModelDescription(hints_init="nearest")
    with pytest.raises(InputError, match="hints_init must be one of"):
        ModelDescription(hints="hints", hints_init="cubic")
    with pytest.raises(InputError, match="input names must differ"):
        ModelDescription(hints="left")
    d = ModelDescription(context="context", hints="hints", hints_init="linear")
    assert d.input_names == ["left", "right", "context", "hints"]
    assert ModelDescription.from_json(d.to_json()) == d


@pytest.mark.parametrize("name, init", [("vpp-synth", "nearest"), ("vpp-synth-v2", "linear")])
def test_the_shipped_network_by_name(name, init):
    assert [m.name for m in shipped.list_models()] == ["vpp-synth", "vpp-synth-v2"]
    entry = shipped.get_model(name)
    assert entry is not None and entry.path.is_file()
    assert file_sha256(entry.path) == entry.sha256
    assert entry.path.stat().st_size <= 20e6
    m = create_matcher("onnx", model=name)
    assert m.info.uses_hints and m.info.uses_context and m.info.divisor == 32
    d = m.description
    assert (d.hints, d.hints_init, d.context, d.dynamic) == ("hints", init, "context", True)
    assert entry.weights_sha256 in d.source


def test_unknown_name_and_damaged_file(tmp_path, monkeypatch):
    with pytest.raises(InputError, match=r"model='vpp-nope' is neither a \.onnx file nor a shipped model name; "
                                         r"shipped: vpp-synth, vpp-synth-v2"):
        create_matcher("onnx", model="vpp-nope")
    entry = shipped.get_model("vpp-synth")
    assert entry is not None
    damaged = tmp_path / entry.file
    shutil.copyfile(entry.path, damaged)
    with damaged.open("r+b") as fh:
        fh.seek(5000)
        fh.write(b"\x00\x01\x02\x03")
    monkeypatch.setattr(shipped, "MODELS_DIR", tmp_path)
    with pytest.raises(PluginError, match="damaged or replaced; reinstall vpp4dc-onnx"):
        create_matcher("onnx", model="vpp-synth")
    damaged.unlink()
    with pytest.raises(PluginError, match="missing from the installed vpp4dc-onnx"):
        create_matcher("onnx", model="vpp-synth")


@pytest.mark.parametrize("name", [m.name for m in shipped.list_models()])
def test_the_card_is_the_torch_weights_card_plus_the_onnx_section(name):
    entry = shipped.get_model(name)
    assert entry is not None
    card = entry.card.read_text(encoding="utf-8")
    assert entry.sha256 in card and entry.weights_sha256 in card and f'model="{name}"' in card
    torch_card = TORCH_CARD.parent / entry.card.name
    if not torch_card.is_file():
        pytest.skip(f"needs the vpp4dc-torch sources beside this plugin ({torch_card} not present)")
    assert card.startswith(torch_card.read_text(encoding="utf-8").rstrip("\n")), \
        f"the ONNX card is out of date: run python plugins/vpp4dc-torch/tools/ship_onnx.py --name {name}"
    torch_file = re.escape(Path(entry.file).stem + ".safetensors")
    shas = re.findall(rf'file="{torch_file}",\n\s+sha256="([0-9a-f]+)"', PRETRAINED.read_text(encoding="utf-8"))
    assert shas == [entry.weights_sha256], \
        f"the shipped ONNX model was exported from other weights: rerun ship_onnx.py --name {name}"


def test_session_options_are_the_documented_ones():
    ort = pytest.importorskip("onnxruntime")
    o = session_options(ort, None)
    assert o.graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    assert o.intra_op_num_threads == process_cpus() >= 1
    assert o.inter_op_num_threads == 1 and o.execution_mode == ort.ExecutionMode.ORT_SEQUENTIAL
    assert o.enable_cpu_mem_arena and o.enable_mem_pattern
    assert session_options(ort, 3).intra_op_num_threads == 3
    if hasattr(os, "sched_getaffinity"):
        assert process_cpus() == len(os.sched_getaffinity(0))
    m = create_matcher("onnx", model="vpp-synth")
    wanted = "CUDAExecutionProvider" if "CUDAExecutionProvider" in ort.get_available_providers() else "CPUExecutionProvider"
    assert m.providers[0] == wanted and m.providers[-1] == "CPUExecutionProvider"


BLOCK_TORCH = "import sys\nsys.modules['torch'] = None  # any import of torch now raises ImportError\n"


def test_the_shipped_network_runs_without_torch():
    """Load the tag and run it on a frame in a process where torch cannot be imported."""
    script = BLOCK_TORCH + textwrap.dedent("""
        import json
        import numpy as np
        from vpp4dc.matching.registry import create_matcher
        m = create_matcher("onnx", model="vpp-synth")
        g = np.random.default_rng(0)
        left = g.uniform(0, 255, (64, 96, 3)).astype(np.float32)
        right = np.roll(left, -6, axis=1)
        hints = np.where(g.random((64, 96)) < 0.05, 6.0, np.nan).astype(np.float32)
        d = m.compute(left, right, context=left, hints=hints)
        inner = d[8:-8, 14:-8]
        assert sys.modules.get("torch") is None
        print(json.dumps(dict(shape=list(d.shape), err=float(np.nanmedian(np.abs(inner - 6))),
                              valid=float(np.isfinite(inner).mean()))))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["shape"] == [64, 96]
    assert res["err"] < 0.5 and res["valid"] > 0.9, res  # a 6 px shift recovered, as the torch weights do
