"""The ``onnx`` matcher on small stereo models written in ONNX here (no torch needed)."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnx", reason="the onnx package (vpp4dc-onnx[testing]) builds the test models")
from sad_models import build_sad_model, onnx, shifted_pair  # noqa: E402

from vpp4dc.errors import InputError, MissingFileError, PluginError  # noqa: E402
from vpp4dc.matching.model_description import METADATA_KEY, ModelDescription  # noqa: E402
from vpp4dc.matching.registry import create_matcher, list_matchers  # noqa: E402
from vpp4dc.testing import check_matcher  # noqa: E402

SHIFT = 6


def _interior(disp: np.ndarray) -> np.ndarray:
    # columns x < shift + 2 see the zeros shifted in, the last two rows/cols a clipped window
    return disp[2:-2, SHIFT + 2:-2]


def test_onnx_is_registered_through_its_entry_point():
    reg = {r.name: r for r in list_matchers()}
    assert reg["onnx"].distribution == "vpp4dc-onnx"


def test_sad_model_recovers_a_constant_shift(sad_model):
    m = create_matcher("onnx", model=str(sad_model))
    left, right = shifted_pair(40, 80, SHIFT)
    disp = m.compute(left, right)
    assert disp.shape == (40, 80) and disp.dtype == np.float32
    assert np.all(_interior(disp) == SHIFT)
    assert m.info.max_disparity == 23 and m.info.divisor == 1 and not m.info.uses_context


@pytest.mark.parametrize("variant", [
    dict(layout="NHWC"),
    dict(channels=1),
    dict(output_factor=-2.0),           # flow-style sign, half-pixel units
    dict(output_factor=0.25),           # fixed-point style: 4 units per pixel
    dict(layout="NHWC", channels=1, output_factor=-1.0),
    dict(names=("img_l", "img_r", "disp_out")),
], ids=["nhwc", "grey", "sign-scale", "scale", "nhwc-grey-sign", "names"])
def test_every_description_field_is_honoured(tmp_path, sad_model, variant):
    plain = create_matcher("onnx", model=str(sad_model))
    other = create_matcher("onnx", model=str(build_sad_model(tmp_path / "v.onnx", **variant)))
    left, right = shifted_pair(32, 72, SHIFT, seed=3)
    a, b = plain.compute(left, right), other.compute(left, right)
    if variant.get("channels") == 1:  # matching grey instead of RGB: same answer where the texture is clear
        assert np.all(_interior(b) == SHIFT)
    else:
        np.testing.assert_array_equal(a, b)


def test_static_model_pads_smaller_frames_and_refuses_larger(tmp_path):
    path = build_sad_model(tmp_path / "static.onnx", size=(48, 96))
    m = create_matcher("onnx", model=str(path))
    left, right = shifted_pair(41, 77, SHIFT, seed=1)
    disp = m.compute(left, right)
    assert disp.shape == (41, 77)
    assert np.all(_interior(disp)[:, :-6] == SHIFT)  # away from the replicated padding on the right
    big_l, big_r = shifted_pair(50, 96, SHIFT)
    with pytest.raises(InputError, match=r"static model of size 48x96.*50x96.*--dynamic"):
        m.compute(big_l, big_r)


def test_fixed_batch_model_runs_a_batch_frame_by_frame(tmp_path, sad_model):
    one = create_matcher("onnx", model=str(build_sad_model(tmp_path / "b1.onnx", batch=1)))
    dyn = create_matcher("onnx", model=str(sad_model))
    pairs = [shifted_pair(24, 64, s, seed=s) for s in (2, 4, 6)]
    lefts, rights = [p[0] for p in pairs], [p[1] for p in pairs]
    a, b = one.compute_batch(lefts, rights), dyn.compute_batch(lefts, rights)
    assert len(a) == 3
    for x, y, (l_, r_) in zip(a, b, pairs):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, dyn.compute(l_, r_))


def test_description_from_metadata_when_no_sidecar(tmp_path):
    path = build_sad_model(tmp_path / "meta.onnx", sidecar=False)
    with pytest.raises(PluginError, match=r"no vpp4dc model description.*meta\.json"):
        create_matcher("onnx", model=str(path))
    proto = onnx.load(str(path))
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(dict(name="from-metadata", max_disparity=23.0))
    onnx.save(proto, str(path))
    m = create_matcher("onnx", model=str(path))
    assert "from-metadata" in m.info.description
    left, right = shifted_pair(32, 64, SHIFT)
    assert np.all(_interior(m.compute(left, right)) == SHIFT)


def test_explicit_description_wins_over_the_sidecar(tmp_path):
    path = build_sad_model(tmp_path / "m.onnx", output_factor=2.0)  # sidecar says scale 0.5
    # scale 1.0 is wrong for this graph (the self-check would refuse it): this tests precedence only
    m = create_matcher("onnx", model=str(path), description={"name": "given", "disparity_scale": 1.0},
                       self_check=False)
    left, right = shifted_pair(32, 64, SHIFT)
    assert np.all(_interior(m.compute(left, right)) == 2 * SHIFT)
    side = tmp_path / "other.json"
    side.write_text(json.dumps({"name": "file", "disparity_scale": 0.5}))
    m2 = create_matcher("onnx", model=str(path), description=str(side))
    assert np.all(_interior(m2.compute(left, right)) == SHIFT)


def test_negative_outputs_become_nan(tmp_path):
    # the graph returns -d but the description claims positive disparities
    path = build_sad_model(tmp_path / "neg.onnx", output_factor=-1.0, description={"disparity_sign": 1})
    m = create_matcher("onnx", model=str(path), self_check=False)  # (the self-check refuses it at load)
    left, right = shifted_pair(32, 64, SHIFT)
    disp = m.compute(left, right)
    assert np.all(np.isnan(_interior(disp)))


def test_context_input(tmp_path):
    m = create_matcher("onnx", model=str(build_sad_model(tmp_path / "ctx.onnx", context=True)))
    assert m.info.uses_context
    left, right = shifted_pair(32, 64, SHIFT)
    with pytest.raises(InputError, match="context"):
        m.compute(left, right)
    disp = m.compute(left, right, context=np.full_like(left, 90.0))
    assert np.all(_interior(disp) == SHIFT)


def test_missing_and_unreadable_model_files(tmp_path):
    with pytest.raises(MissingFileError, match="does not exist"):
        create_matcher("onnx", model=str(tmp_path / "nope.onnx"))
    with pytest.raises(InputError, match="model=... is required"):
        create_matcher("onnx", model="")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(np.random.default_rng(0).bytes(2000))
    with pytest.raises(PluginError, match="not a model ONNX Runtime can load"):
        create_matcher("onnx", model=str(junk))
    truncated = tmp_path / "trunc.onnx"
    good = build_sad_model(tmp_path / "good.onnx")
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(PluginError, match="not a model ONNX Runtime can load"):
        create_matcher("onnx", model=str(truncated))


def _classifier(path: Path) -> Path:
    """An ONNX model that is not a stereo model: one image in, 10 scores out."""
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, 32, 32])
    y = helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, 10])
    w = helper.make_tensor("w", TensorProto.FLOAT, [3 * 32 * 32, 10], np.zeros(3 * 32 * 32 * 10, np.float32))
    nodes = [helper.make_node("Flatten", ["input"], ["flat"]), helper.make_node("MatMul", ["flat", "w"], ["scores"])]
    model = helper.make_model(helper.make_graph(nodes, "cls", [x], [y], [w]),
                              opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def test_an_onnx_file_that_is_not_a_stereo_model_is_refused(tmp_path):
    path = _classifier(tmp_path / "classifier.onnx")
    with pytest.raises(PluginError, match="no vpp4dc model description"):
        create_matcher("onnx", model=str(path))
    with pytest.raises(PluginError, match=r"input\(s\) \['left', 'right'\].*graph inputs: \['input'\]"):
        create_matcher("onnx", model=str(path), description={"output": "scores"})
    # two inputs and one output with stereo names, but vectors, not images
    from onnx import TensorProto, helper

    vec = [helper.make_tensor_value_info(n, TensorProto.FLOAT, [1, 10]) for n in ("left", "right")]
    out = helper.make_tensor_value_info("disparity", TensorProto.FLOAT, [1, 10])
    model = helper.make_model(helper.make_graph([helper.make_node("Add", ["left", "right"], ["disparity"])],
                                                "vectors", vec, [out]), opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(tmp_path / "vectors.onnx"))
    with pytest.raises(PluginError, match=r"input 'left' has shape \[1, 10\]; a stereo model takes 4-D NCHW"):
        create_matcher("onnx", model=str(tmp_path / "vectors.onnx"), description={})


def test_graph_and_description_disagree(tmp_path, sad_model):
    with pytest.raises(PluginError, match=r"3 channels .*color='grey'"):
        create_matcher("onnx", model=str(sad_model), description={"color": "grey"})
    with pytest.raises(PluginError, match=r"output 'depth' is not in the graph"):
        create_matcher("onnx", model=str(sad_model), description={"output": "depth"})
    static = build_sad_model(tmp_path / "s.onnx", size=(32, 64))
    with pytest.raises(PluginError, match="fixed size .* dynamic=true"):
        create_matcher("onnx", model=str(static), description={"dynamic": True})
    with pytest.raises(PluginError, match="the description says 64x64"):
        create_matcher("onnx", model=str(static), description={"dynamic": False, "height": 64, "width": 64})
    with pytest.raises(PluginError, match=r"graph input\(s\) \['context'\] are not described"):
        create_matcher("onnx", model=str(build_sad_model(tmp_path / "c.onnx", context=True)),
                       description={"context": None})


def test_wrong_output_shape_is_reported_at_run_time(tmp_path):
    from onnx import TensorProto, helper

    path = build_sad_model(tmp_path / "half.onnx")
    proto = onnx.load(str(path))
    out = proto.graph.output[0].name
    last = [n for n in proto.graph.node if out in n.output][0]
    last.output[0] = "full"
    proto.graph.node.append(helper.make_node("AveragePool", ["full"], [out], kernel_shape=[2, 2], strides=[2, 2]))
    del proto.graph.output[:]
    proto.graph.output.append(helper.make_tensor_value_info(out, TensorProto.FLOAT, ["batch", 1, None, None]))
    onnx.save(proto, str(path))
    m = create_matcher("onnx", model=str(path), self_check=False)  # (the self-check would refuse it at load)
    left, right = shifted_pair(32, 64, SHIFT)
    with pytest.raises(PluginError, match=r"returned 'disparity' of shape \(1, 1, 16, 32\).*\(1, 1, 32, 64\)"):
        m.compute(left, right)


@pytest.mark.parametrize("bad,match", [
    ({"layout": "CHW"}, "layout must be one of"),
    ({"color": "rgba"}, "color must be one of"),
    ({"unknown_key": 1}, r"unknown key\(s\) \['unknown_key'\]"),
    ({"format": "other/2"}, "format 'other/2'"),
    ({"std": [1, 0, 1]}, "std must not contain 0"),
    ({"disparity_sign": 2}, "disparity_sign must be 1 or -1"),
    ({"disparity_scale": 0}, "disparity_scale must be > 0"),
    ({"divisor": 0}, "divisor must be an integer >= 1"),
    ({"dynamic": False}, "static model .* needs height"),
    ({"dynamic": False, "height": 50, "width": 64, "divisor": 32}, "height=50 is not a multiple of divisor=32"),
    ({"input_range": [1, 0]}, "input_range"),
    ({"left": "x", "right": "x"}, "input names must differ"),
])
def test_bad_descriptions_name_the_field(sad_model, bad, match):
    with pytest.raises(InputError, match=match):
        create_matcher("onnx", model=str(sad_model), description=bad)


def test_description_json_round_trip():
    d = ModelDescription(name="x", context="ctx", layout="NHWC", color="bgr", mean=[0.485, 0.456, 0.406],
                         std=(0.229, 0.224, 0.225), input_range=(0, 1), divisor=32, dynamic=False, height=64, width=96)
    assert ModelDescription.from_json(d.to_json()) == d
    with pytest.raises(InputError, match="not valid JSON"):
        ModelDescription.from_json("{")


def test_normalisation_and_colour_order_reach_the_graph(tmp_path):
    """A model whose output is its own left input tells exactly what the runtime fed it."""
    from onnx import TensorProto, helper

    path = tmp_path / "echo.onnx"
    shape = ["batch", 3, "h", "w"]
    nodes = [helper.make_node("Slice", ["left", "c0", "c1", "ax"], ["first"]),  # channel 0
             helper.make_node("Add", ["first", "zero_r"], ["disparity"])]
    inits = [helper.make_tensor("c0", TensorProto.INT64, [1], [0]), helper.make_tensor("c1", TensorProto.INT64, [1], [1]),
             helper.make_tensor("ax", TensorProto.INT64, [1], [1])]
    nodes.insert(0, helper.make_node("ReduceMean", ["right"], ["rmean"], keepdims=0))
    nodes.insert(1, helper.make_node("Mul", ["rmean", "zero"], ["zero_r"]))
    inits.append(helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0]))
    graph = helper.make_graph(nodes, "echo", [helper.make_tensor_value_info("left", TensorProto.FLOAT, shape),
                                             helper.make_tensor_value_info("right", TensorProto.FLOAT, shape)],
                              [helper.make_tensor_value_info("disparity", TensorProto.FLOAT, ["batch", 1, "h", "w"])],
                              inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    img = np.zeros((4, 6, 3), np.float32)
    img[..., 0], img[..., 2] = 200.0, 51.0
    m = create_matcher("onnx", model=str(path), description=dict(
        color="bgr", input_range=(0, 1), mean=[0.1, 0.2, 0.3], std=[0.5, 0.5, 0.5]), self_check=False)  # an echo
    # channel 0 of a BGR input is blue: ((51 / 255) - 0.1) / 0.5 = 0.2
    np.testing.assert_allclose(m.compute(img, img), 0.2, atol=1e-6)


def test_unknown_or_absent_provider_lists_the_available_ones(sad_model):
    import onnxruntime as ort

    with pytest.raises(InputError, match=r"'warp-drive'.*available: \["):
        create_matcher("onnx", model=str(sad_model), providers="warp-drive")
    if "CUDAExecutionProvider" not in ort.get_available_providers():
        with pytest.raises(InputError, match="CUDAExecutionProvider.*not available"):
            create_matcher("onnx", model=str(sad_model), providers="cuda")
    m = create_matcher("onnx", model=str(sad_model), providers=["CPUExecutionProvider"], threads=1)
    assert m.providers == ["CPUExecutionProvider"]
    with pytest.raises(InputError, match="threads"):
        create_matcher("onnx", model=str(sad_model), threads=0)


def test_pickle_round_trip_recreates_the_session(sad_model):
    m = create_matcher("onnx", model=str(sad_model), threads=1)
    clone = pickle.loads(pickle.dumps(m))
    left, right = shifted_pair(24, 48, SHIFT)
    np.testing.assert_array_equal(m.compute(left, right), clone.compute(left, right))


def test_the_conformance_kit_passes(sad_model):
    results = check_matcher("onnx", options={"model": str(sad_model)}, on_fail="return")
    failed = {r.check: r.message for r in results if r.status == "fail"}
    assert not failed, failed
    assert {r.check for r in results if r.status == "pass"} >= {"output_contract", "constant_shift", "picklable"}


BLOCK_TORCH = textwrap.dedent("""
    import importlib.abc, sys
    class _NoTorch(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ImportError(f"torch is blocked in this test ({name})")
            return None
    sys.meta_path.insert(0, _NoTorch())
""")


def test_runs_end_to_end_without_torch(tmp_path, sad_model):
    """The distribution imports and runs, and `vpp4dc complete --matcher onnx` works, with torch blocked."""
    import cv2

    g = np.random.default_rng(0)
    h, w, f, b = 48, 96, 100.0, 0.1
    image = g.integers(0, 256, (h, w, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "image.png"), image)
    sparse = np.zeros((h, w), np.float32)
    ys, xs = g.integers(0, h, 300), g.integers(0, w, 300)
    sparse[ys, xs] = f * b / 8.0  # a fronto-parallel plane at disparity 8
    np.save(tmp_path / "sparse.npy", sparse)
    script = BLOCK_TORCH + textwrap.dedent(f"""
        import numpy as np
        from vpp4dc.cli import main
        from vpp4dc.matching.registry import create_matcher
        m = create_matcher("onnx", model={str(sad_model)!r})
        rc = main(["complete", "--image", {str(tmp_path / 'image.png')!r}, "--sparse", {str(tmp_path / 'sparse.npy')!r},
                   "--focal", "{f}", "--baseline", "{b}", "--matcher", "onnx", "--model", {str(sad_model)!r},
                   "-o", {str(tmp_path / 'out')!r}])
        assert rc == 0, rc
        assert "torch" not in sys.modules
        print("OK", sorted(p for p in __import__("os").listdir({str(tmp_path / 'out')!r})))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "OK" in proc.stdout
    depth = np.load(next((tmp_path / "out").glob("*depth.npy")))
    # the completed plane: depth f*b/8 = 1.25 m where the matcher saw the pattern
    inner = depth[8:-8, 24:-8]
    assert np.nanmedian(np.abs(inner - f * b / 8.0)) < 0.05
