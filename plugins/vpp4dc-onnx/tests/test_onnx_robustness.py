"""Issue 16, ONNX: crafted model descriptions (item 8), oversized or deeply nested descriptions and
runs that cannot fit in memory (item 12), external-data paths escaping the model's folder (item 13)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnx", reason="the onnx package (vpp4dc-onnx[testing]) builds the test models")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402
from sad_models import build_sad_model, onnx, shifted_pair  # noqa: E402

import vpp4dc.validation  # noqa: E402
from vpp4dc.errors import InputError, PluginError  # noqa: E402
from vpp4dc.matching.model_description import METADATA_KEY, ModelDescription  # noqa: E402
from vpp4dc.matching.registry import create_matcher  # noqa: E402
from vpp4dc_onnx.external_data import check_external_data, external_locations  # noqa: E402

SHIFT = 6


# --------------------------------------------------------------------------- item 8: crafted descriptions
@pytest.mark.parametrize("bad,match", [
    ({"mean": 1e38}, r"map the 0\.\.255 images to .*check the mean and std"),
    ({"mean": [0, float("nan"), 0]}, "mean must be finite"),
    ({"std": [1, float("nan"), 1]}, "std must be finite"),
    ({"std": -1}, "std must be > 0"),
    ({"std": 1e-30}, "map the 0..255 images to"),
    ({"std": 1e30}, "span at least"),
    ({"input_range": [0, float("inf")]}, "input_range must be finite"),
    ({"input_range": "0,255"}, "input_range must be two numbers"),
    ({"mean": "0.5"}, "mean must be a number or a list"),
    ({"disparity_scale": 1e9}, "disparity_scale must be > 0"),
    ({"disparity_scale": float("nan")}, "disparity_scale must be > 0"),
    ({"disparity_sign": True}, "disparity_sign must be 1 or -1"),
    ({"divisor": 10**6}, "divisor must be an integer >= 1 and <= 1024"),
    ({"max_disparity": -5}, "max_disparity must be null or a number"),
    ({"max_disparity": float("inf")}, "max_disparity must be null or a number"),
    ({"dynamic": "false"}, "dynamic must be true or false"),
    ({"left": 5}, "left must be a non-empty name"),
    ({"right": ""}, "right must be a non-empty name"),
    ({"output": "left"}, "output 'left' is also named as an input"),
    ({"source": ["x"]}, "source must be a string"),
])
def test_crafted_descriptions_are_refused_naming_the_field(sad_model, bad, match):
    with pytest.raises(InputError, match=match):
        create_matcher("onnx", model=str(sad_model), description=bad)


def test_swapped_left_and_right_fail_the_self_check_at_load(sad_model):
    # the graph matches its views: with left/right swapped it finds no positive disparity
    with pytest.raises(PluginError, match=r"fails its self-check.*with the views swapped it returns 4 px for 4 px.*"
                                         r"left and right are probably swapped"):
        create_matcher("onnx", model=str(sad_model), description={"left": "right", "right": "left"})
    # opting out loads it (and it is then garbage: the documented risk of self_check=False)
    m = create_matcher("onnx", model=str(sad_model), description={"left": "right", "right": "left"},
                       self_check=False)
    left, right = shifted_pair(32, 64, SHIFT)
    assert not np.nanmedian(m.compute(left, right)[:, 2 * SHIFT:]) == pytest.approx(SHIFT, abs=1)


def test_a_wrong_sign_or_scale_fails_the_self_check(tmp_path):
    neg = build_sad_model(tmp_path / "neg.onnx", output_factor=-1.0, description={"disparity_sign": 1})
    with pytest.raises(PluginError, match=r"output is -1 x the disparity.*disparity_sign is probably wrong"):
        create_matcher("onnx", model=str(neg))
    double = build_sad_model(tmp_path / "double.onnx", output_factor=2.0, description={"disparity_scale": 1.0})
    with pytest.raises(PluginError, match=r"output is 2 x the disparity \(8 px for 4 px, 16 px for 8 px\): "
                                             r"disparity_scale is probably wrong \(multiply .* by 0\.5\)"):
        create_matcher("onnx", model=str(double))
    # the right description passes and recovers the shift
    m = create_matcher("onnx", model=str(build_sad_model(tmp_path / "ok.onnx", output_factor=-2.0)))
    left, right = shifted_pair(32, 64, SHIFT)
    assert np.nanmedian(m.compute(left, right)[:, 2 * SHIFT:]) == SHIFT


def test_a_model_that_is_only_inaccurate_is_not_refused():
    # untrained weights or a network that follows its hints: no evidence against the description
    from vpp4dc_onnx.matcher import diagnose_self_check

    assert diagnose_self_check(4, lambda d, swap=False: 0.3) == ""  # constant, whatever the shift
    assert diagnose_self_check(4, lambda d, swap=False: float("nan")) == ""  # mostly invalid
    assert diagnose_self_check(4, lambda d, swap=False: 4.0 if not swap else float("nan")) == ""  # right
    assert "disparity_sign" in diagnose_self_check(4, lambda d, swap=False: -d)
    assert "swapped" in diagnose_self_check(4, lambda d, swap=False: d if swap else float("nan"))


def test_the_shipped_model_passes_its_self_check_quickly():
    t0 = time.perf_counter()
    create_matcher("onnx", model="vpp-synth", threads=1, self_check=False)
    bare = time.perf_counter() - t0
    t0 = time.perf_counter()
    m = create_matcher("onnx", model="vpp-synth", threads=1)
    checked = time.perf_counter() - t0
    assert m.info.uses_hints
    assert checked - bare < 5.0  # one inference at 64 x 96 (about 0.45 s on one CPU thread)


# --------------------------------------------------------------------------- item 12: sizes and nesting
def test_a_static_64000_square_description_is_refused_before_anything_is_allocated(tmp_path):
    path = build_sad_model(tmp_path / "huge.onnx", max_disp=2, size=(64000, 64000))
    with pytest.raises(InputError, match=r"static model .* needs height in 1\.\.16384 px, got 64000"):
        create_matcher("onnx", model=str(path))


def test_a_200k_deep_description_is_refused_without_recursion_error(tmp_path, sad_model):
    deep = '{"name": ' + "[" * 200_000 + "]" * 200_000 + "}"
    with pytest.raises(InputError, match="nested more than 64 levels"):
        ModelDescription.from_json(deep)
    side = tmp_path / "deep.json"
    side.write_text(deep)
    with pytest.raises(InputError, match="nested more than 64 levels"):
        create_matcher("onnx", model=str(sad_model), description=str(side))
    # in the model's metadata too
    proto = onnx.load(str(sad_model))
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, deep
    meta = tmp_path / "meta.onnx"
    onnx.save(proto, str(meta))
    with pytest.raises(InputError, match=r"metadata 'vpp4dc'.*nested more than 64 levels"):
        create_matcher("onnx", model=str(meta))
    with pytest.raises(InputError, match="at most 1000000"):
        ModelDescription.from_json('{"source": "' + "x" * 1_000_001 + '"}')


def test_a_run_that_cannot_fit_in_memory_is_refused_with_the_estimate(sad_model, monkeypatch):
    m = create_matcher("onnx", model=str(sad_model))
    assert m.memory_bytes((6000, 8000)) > 48e6 * 2000  # an 8000 x 6000 frame: about 97 GB
    monkeypatch.setattr(vpp4dc.validation, "available_memory", lambda: 50_000_000)
    left, right = shifted_pair(256, 256, SHIFT)
    with pytest.raises(InputError, match=r"onnx: sad-24 on 1 frame\(s\) of 256x256 .*needs about 0\.13\d* GB.*"
                                          r"0\.05 GB are available: downscale the frames"):
        m.compute(left, right)
    monkeypatch.setattr(vpp4dc.validation, "available_memory", lambda: 10**12)
    assert np.isfinite(m.compute(left, right)).any()


def test_a_batch_too_big_for_memory_runs_in_chunks_that_fit(sad_model, monkeypatch):
    """An ensemble's members (or a batch of big frames) that fit one by one but not together run
    in chunks: the same maps as frame by frame, and the session never sees more than fits; the
    memory a single-frame run left in the runtime's arena counts as reusable."""
    left, right = shifted_pair(256, 256, SHIFT)
    lefts = [left, np.roll(left, 3, axis=0), np.roll(left, 7, axis=0), left[:, ::-1].copy(), left]
    rights = [right, np.roll(right, 3, axis=0), np.roll(right, 7, axis=0), right[:, ::-1].copy(), right]
    reference = create_matcher("onnx", model=str(sad_model))
    one_by_one = [reference.compute(a, b) for a, b in zip(lefts, rights)]
    m = create_matcher("onnx", model=str(sad_model))
    per_frame = m.memory_bytes((256, 256), 1)
    monkeypatch.setattr(vpp4dc.validation, "available_memory", lambda: int(per_frame * 2.5))  # 2 frames fit
    seen: list[int] = []
    run = m.session.run
    monkeypatch.setattr(m.session, "run", lambda names, feeds, options=None: seen.append(len(next(iter(feeds.values()))))
                        or run(names, feeds, options))
    batched = m.compute_batch(lefts, rights)
    assert seen == [2, 2, 1]
    for a, b in zip(batched, one_by_one):
        np.testing.assert_array_equal(a, b)
    # the 2-frame chunks shrank the arena back, the last 1-frame chunk left its memory reserved
    # and reusable: with 2.5 frames' worth more available, 3 fit
    seen.clear()
    m.compute_batch(lefts, rights)
    assert seen == [3, 2]
    fresh = create_matcher("onnx", model=str(sad_model))
    monkeypatch.setattr(vpp4dc.validation, "available_memory", lambda: per_frame // 2)  # not even one frame
    with pytest.raises(InputError, match=r"on 1 frame\(s\) of 256x256 .*GB are available: downscale the frames"):
        fresh.compute_batch(lefts, rights)


# --------------------------------------------------------------------------- item 13: external data
def _external_model(folder: Path, location: str, *, offset: int | None = None, length: int | None = None) -> Path:
    """A tiny graph (y = x + w) whose initializer ``w`` points at ``location`` (written by hand)."""
    w = numpy_helper.from_array(np.zeros((1,), np.float32), "w")
    w.ClearField("raw_data")
    w.data_location = TensorProto.EXTERNAL
    for key, value in (("location", location), ("offset", offset), ("length", length)):
        if value is not None:
            entry = w.external_data.add()
            entry.key, entry.value = key, str(value)
    graph = helper.make_graph([helper.make_node("Add", ["x", "w"], ["y"])], "g",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])], [w])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = folder / "model.onnx"
    path.write_bytes(model.SerializeToString())
    return path


@pytest.fixture()
def secret(tmp_path):
    outside = tmp_path / "secret.bin"
    outside.write_bytes(np.float32(42).tobytes())
    folder = tmp_path / "models"
    folder.mkdir()
    return outside, folder


def test_external_data_leaving_the_folder_with_dotdot_is_refused(secret):
    outside, folder = secret
    path = _external_model(folder, "../secret.bin")
    with pytest.raises(PluginError, match=r"tensor 'w' .*'\.\./secret\.bin', which leaves the model's folder"):
        create_matcher("onnx", model=str(path), description={}, self_check=False)


def test_external_data_at_an_absolute_path_is_refused(secret):
    outside, folder = secret
    path = _external_model(folder, str(outside))
    with pytest.raises(PluginError, match="at the absolute path"):
        check_external_data(path)


@pytest.mark.skipif(not hasattr(os, "symlink"), reason="needs symlinks")
def test_external_data_through_a_symlink_out_of_the_folder_is_refused(secret):
    outside, folder = secret
    (folder / "weights.bin").symlink_to(outside)
    path = _external_model(folder, "weights.bin")
    with pytest.raises(PluginError, match=r"resolves \(symlinks followed\) to .*secret\.bin, outside"):
        check_external_data(path)
    (folder / "sub").symlink_to(outside.parent, target_is_directory=True)  # a folder link, likewise
    path = _external_model(folder, "sub/secret.bin")
    with pytest.raises(PluginError, match="outside the model's folder"):
        check_external_data(path)


def test_external_data_missing_or_out_of_bounds_is_refused(secret):
    _, folder = secret
    with pytest.raises(PluginError, match="does not exist"):
        check_external_data(_external_model(folder, "nothing.bin"))
    (folder / "w.bin").write_bytes(b"\0" * 4)
    with pytest.raises(PluginError, match=r"offset 4 \+ length 4 do not fit the file \(4 bytes\)"):
        check_external_data(_external_model(folder, "w.bin", offset=4, length=4))
    with pytest.raises(PluginError, match="names no location"):
        check_external_data(_external_model(folder, ""))
    assert check_external_data(_external_model(folder, "w.bin", offset=0, length=4)) == 1


def test_external_data_in_a_subgraph_is_found(secret):
    outside, folder = secret
    inner = _external_model(folder, "../secret.bin")
    sub = onnx.load(str(inner), load_external_data=False).graph
    node = helper.make_node("If", ["c"], ["y"], then_branch=sub, else_branch=sub)
    graph = helper.make_graph([node], "outer", [helper.make_tensor_value_info("c", TensorProto.BOOL, [])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])])
    data = helper.make_model(graph).SerializeToString()
    assert [name for name, _ in external_locations(data)] == ["w", "w"]
    (folder / "outer.onnx").write_bytes(data)
    with pytest.raises(PluginError, match="leaves the model's folder"):
        check_external_data(folder / "outer.onnx")


def test_a_model_with_its_external_data_in_its_folder_loads_and_runs(tmp_path):
    path = build_sad_model(tmp_path / "ext.onnx", max_disp=12)
    proto = onnx.load(str(path))
    # float tensors as raw_data (the ones onnx moves out); the int64 shapes stay inline for shape inference
    raw = [numpy_helper.from_array(numpy_helper.to_array(t), t.name) if t.data_type == TensorProto.FLOAT else t
           for t in proto.graph.initializer]
    del proto.graph.initializer[:]
    proto.graph.initializer.extend(raw)
    onnx.save(proto, str(path), save_as_external_data=True, all_tensors_to_one_file=True, location="ext.bin",
              size_threshold=0)
    assert check_external_data(path) > 0
    m = create_matcher("onnx", model=str(path))
    left, right = shifted_pair(32, 64, SHIFT)
    assert np.nanmedian(m.compute(left, right)[:, 2 * SHIFT:]) == SHIFT


def test_a_truncated_model_file_is_a_plugin_error(tmp_path, sad_model):
    bad = tmp_path / "cut.onnx"
    data = sad_model.read_bytes()
    bad.write_bytes(data[: len(data) // 2] + b"location")
    with pytest.raises(PluginError, match="not a well-formed ONNX model"):
        check_external_data(bad)
    empty = tmp_path / "empty.onnx"
    empty.write_bytes(b"")
    with pytest.raises(PluginError, match="is empty"):
        check_external_data(empty)
    (tmp_path / "dir.onnx").mkdir()
    with pytest.raises(PluginError, match="cannot be read"):
        check_external_data(tmp_path / "dir.onnx")


def test_descriptions_written_by_export_still_round_trip():
    d = ModelDescription(name="x", context="ctx", hints="h", hints_init="nearest", mean=[0.485, 0.456, 0.406],
                         input_range=(0, 1), std=[0.229, 0.224, 0.225], divisor=32, max_disparity=192.0)
    assert ModelDescription.from_json(d.to_json()) == d
    assert json.loads(d.to_json())["format"] == "vpp4dc-stereo-model/1"
