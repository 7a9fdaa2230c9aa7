"""vpp4dc.completion.methods: one way from a method description to a frame's outputs (issue 15)."""

from __future__ import annotations

import ast
import filecmp
import json
import math
from pathlib import Path

import numpy as np
import pytest
from frames import plane_frame_files

from vpp4dc.cli import main
from vpp4dc.completion.methods import (
    MethodSpec,
    build_method,
    file_safe,
    finite_depth,
    gpus_per_worker,
    method_from_args,
    method_from_flags,
    output_paths,
    write_outputs,
)
from vpp4dc.errors import InputError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.io import read_depth

ROOT = Path(__file__).resolve().parents[1]


def test_the_flags_of_complete_become_one_method_spec():
    spec = method_from_flags(matcher="sgm", matcher_options='{"num_disparities": 32}', weights="w.pth",
                             model="m.onnx", pattern="adaptive", pattern_options={"patch_size": 3},
                             baseline=0.3, direction="left", fill=12.0, no_padding=True, seed=4,
                             fusion="linear", fusion_radius=2.0)
    assert spec == MethodSpec(label="complete", kind="vpp", name="sgm",
                              options={"num_disparities": 32, "weights": "w.pth", "model": "m.onnx"},
                              pattern="adaptive", pattern_options={"patch_size": 3}, baseline_m=0.3, seed=4,
                              projector_options={"fill": 12.0, "pad": False},
                              fusion={"method": "linear", "radius": 2.0}, direction="left")
    plain = method_from_flags()
    assert plain.name == "sgm" and plain.fusion is None and plain.options == {} and plain.baseline_m is None
    assert plain.projector_options == {"fill": 0.0, "pad": True}


def test_parsed_cli_arguments_give_the_same_spec_as_the_flags():
    from vpp4dc.cli import build_parser

    args = build_parser().parse_args(["demo", "--matcher", "sgm", "--pattern", "rgb", "--fusion", "nearest",
                                      "--seed", "3"])
    assert method_from_args(args, label="demo") == method_from_flags(pattern="rgb", fusion="nearest", seed=3,
                                                                     label="demo")
    # an explicit matcher without --pattern keeps the random pattern
    args = build_parser().parse_args(["complete", "--matcher", "bm", "-o", "x"])
    assert method_from_args(args).pattern == "random"


@pytest.mark.parametrize("kwargs,message", [
    ({"matcher_options": "{bad"}, "--matcher-options: not valid JSON"),
    ({"pattern_options": "[1, 2]"}, "--pattern-options: expected a JSON object"),
    ({"direction": "up"}, "direction must be one of"),
])
def test_bad_flags_are_named(kwargs, message):
    with pytest.raises(InputError, match=message):
        method_from_flags(**kwargs)


def test_a_built_method_makes_the_pipeline_of_each_frame(plane_scene):
    method = build_method("vpp:sgm:random")
    k = Intrinsics(fx=200, fy=200, cx=80, cy=48)
    pipe = method.pipeline(k, 0.4)
    assert pipe.rig.baseline == 0.4 and pipe.rig.intrinsics == k
    assert pipe.matcher is method.matcher and pipe.pattern is method.pattern  # built once, reused
    fixed = build_method(MethodSpec(label="b", kind="vpp", name="sgm", baseline_m=0.25))
    assert fixed.pipeline(k, 0.4).rig.baseline == 0.25  # the spec's baseline wins over the frame's
    with pytest.raises(InputError, match="no virtual baseline"):
        method.pipeline(k)
    nearest = build_method("nearest")
    with pytest.raises(InputError, match="has no pipeline"):
        nearest.pipeline(k, 0.4)
    sparse = np.zeros_like(plane_scene["depth"])
    sparse[::8, ::8] = plane_scene["depth"][::8, ::8]
    depth, completion = nearest.complete(plane_scene["image"], sparse)
    assert completion is None and depth.shape == sparse.shape and np.all(depth > 0)
    depth, completion = build_method(MethodSpec(label="s", kind="vpp", name="sgm",
                                                options={"num_disparities": 32})).complete(
        plane_scene["image"], sparse, k, 0.2)
    assert completion is not None and completion.depth is depth
    assert np.nanmedian(np.abs(depth - plane_scene["depth"]) / plane_scene["depth"]) < 0.03


def test_gpus_per_worker_follows_the_device_option():
    cpu = MethodSpec(label="a", kind="vpp", name="sgm")
    cuda = MethodSpec(label="b", kind="vpp", name="raft-stereo", options={"device": "cuda:1"})
    assert gpus_per_worker([cpu, MethodSpec.parse("nearest")]) == 0.0
    assert gpus_per_worker([cpu, cuda]) == 1.0


def test_one_frame_is_written_as_one_set(tmp_path):
    depth = np.array([[1.5, np.nan], [np.inf, 300.0]], dtype=np.float32)
    paths = output_paths(tmp_path, "f")
    assert [p.name for p in paths.values()] == ["f_depth.png", "f_depth.npy", "f_depth_color.png"]
    written = write_outputs(paths, depth)
    assert written == {k: str(v) for k, v in paths.items()}
    npy = np.load(paths["npy"])
    assert npy.dtype == np.float32 and npy.tolist() == [[1.5, 0.0], [0.0, 300.0]]  # no estimate = 0
    png = read_depth(paths["png"])
    assert png[0, 0] == pytest.approx(1.5, abs=1 / 256) and png[1, 1] == pytest.approx(255.0, abs=1 / 256)
    assert paths["preview"].stat().st_size > 0
    only = write_outputs({"npy": tmp_path / "x.npy"}, depth)
    assert list(only) == ["npy"] and not (tmp_path / "x.png").exists()
    with pytest.raises(InputError, match="unknown roles"):
        write_outputs({"tiff": tmp_path / "x.tif"}, depth)
    assert finite_depth([[np.nan, -np.inf]]).tolist() == [[0.0, 0.0]]


def test_file_safe_names_are_stable():
    assert file_safe("a b/c") == "a_b_c" and file_safe(file_safe("a b/c")) == "a_b_c"
    assert file_safe("///") == "frame" and file_safe("x.y+z-1") == "x.y+z-1"


def test_complete_on_one_frame_and_on_its_folder_write_the_same_files(tmp_path, capsys):
    """``complete --image`` and ``complete --input-folder`` go through one builder and one writer."""
    root = tmp_path / "data"
    plane_frame_files(root)
    common = ["--matcher-options", '{"num_disparities": 16}', "--baseline", "0.2", "--pattern", "adaptive"]
    assert main(["complete", "--image", str(root / "image" / "frame0.png"), "--sparse",
                 str(root / "sparse" / "frame0.png"), "--intrinsics", str(root / "intrinsics.txt"),
                 "-o", str(tmp_path / "one"), *common]) == 0
    single = json.loads(capsys.readouterr().out)
    assert main(["complete", "--input-folder", str(root), "--kind", "folder", "-o", str(tmp_path / "all"),
                 *common]) == 0
    capsys.readouterr()
    for role, path in output_paths(tmp_path / "one", "frame0").items():
        assert single["outputs"][role] == str(path)
        assert filecmp.cmp(path, tmp_path / "all" / path.name, shallow=False), role


def test_demo_and_cli_do_not_import_each_other():
    """The commands share the method builder, not each other's code (no cli <-> demo cycle)."""
    def imported(path: Path) -> set[str]:
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
            elif isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
        return names

    assert "vpp4dc.cli" not in imported(ROOT / "vpp4dc" / "demo.py")
    for name in ("cli.py", "demo.py", "evaluation/runner.py", "runs/folder.py"):
        assert "vpp4dc.completion.methods" in imported(ROOT / "vpp4dc" / name), name


def test_the_spec_json_round_trip_is_what_records_store():
    spec = MethodSpec.parse('{"matcher": "sgm", "options": {"x": [1, 2]}, "fusion": {"radius": 2}}')
    assert spec.label == "vpp-sgm-random" and spec.kind == "vpp"
    stored = spec.as_json()
    assert stored["options"] == {"x": [1, 2]} and stored["fusion"] == {"radius": 2}
    assert json.loads(json.dumps(stored)) == stored
    assert math.isinf(method_from_flags(fusion="linear").fusion["radius"])
