"""`vpp4dc export`: each torch port to ONNX, run in ONNX Runtime, compared with torch.

Uses the reference random weights from ../shared/reference/ at small sizes; with --dynamic
the exported model also runs at a second size.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")
ort = pytest.importorskip("onnxruntime", reason="needs onnxruntime (the vpp4dc-onnx plugin) to run exported models")
onnx = pytest.importorskip("onnx", reason="needs the onnx package (vpp4dc-torch[export])")

from vpp4dc.cli import main  # noqa: E402
from vpp4dc.errors import DataFileError, InputError  # noqa: E402
from vpp4dc.matching.model_description import METADATA_KEY, ModelDescription  # noqa: E402
from vpp4dc.matching.registry import create_matcher  # noqa: E402

REF = Path(__file__).resolve().parents[3].parent / "shared" / "reference"
ITERS = 3
CASES = {
    "raft-default": ("raft-stereo", "raftstereo-default.random.pth", {}),
    "raft-realtime": ("raft-stereo", "raftstereo-realtime.random.pth", {"config": "realtime"}),
    "raft-context": ("raft-stereo", "raftstereo-default.random.pth", {"context_variant": True}),
    "igev": ("igev-stereo", "igev-stereo.random.pth", {}),
}
# The official exporters reach about 1e-5 px; these untrained networks give outputs of tens
# of pixels, so allow float32 reassociation error relative to that.
TOL_PX = 1e-3


def _weights(name: str) -> Path:
    path = REF / name
    if not path.exists():
        pytest.skip(f"needs {path} (the reference weights in ../shared, not present here)")
    return path


def _frames(h: int, w: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    g = np.random.default_rng(seed)
    left = g.uniform(0, 255, (h, w, 3)).astype(np.float32)
    return left, np.roll(left, -5, axis=1), g.uniform(0, 255, (h, w, 3)).astype(np.float32)


def _max_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Max |a - b| where both are finite; a pixel NaN in just one of them (a value within
    rounding of 0 on the other side of the sign test) counts as its finite value."""
    assert np.isfinite(a).sum() > 100 and np.isfinite(b).sum() > 100
    both = np.isfinite(a) & np.isfinite(b)
    one = np.where(np.isfinite(a), a, b)[np.isfinite(a) ^ np.isfinite(b)]
    return max(float(np.abs(a - b)[both].max()), float(np.abs(one).max()) if one.size else 0.0)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from vpp4dc_torch.export import export_onnx

    out: dict[str, tuple[Path, dict]] = {}
    folder = tmp_path_factory.mktemp("export")

    def get(case: str) -> tuple[Path, dict]:
        if case not in out:
            matcher, weights, options = CASES[case]
            # verify=False: these tests compare with torch themselves (the verification's own
            # tests: test_export_vpp_synth.py and test_cli_export_static_model)
            res = export_onnx(matcher, weights=_weights(weights), height=64, width=128, dynamic=True,
                              iters=ITERS, options=options, output=folder / f"{case}.onnx", verify=False)
            assert res.verification is None
            out[case] = (res.model, {"weights": str(_weights(weights)), "iters": ITERS, "device": "cpu", **options})
        return out[case]
    return get


@pytest.mark.parametrize("case", list(CASES))
def test_exported_model_matches_torch_at_two_sizes(exported, case):
    path, torch_options = exported(case)
    matcher = CASES[case][0]
    on = create_matcher("onnx", model=str(path), threads=2)
    tm = create_matcher(matcher, **torch_options)
    assert on.info.uses_context == tm.info.uses_context and on.info.divisor == tm.info.divisor == 32
    for (h, w), seed in (((64, 128), 0), ((90, 150), 1)):  # the second size is padded to 96 x 160
        left, right, context = _frames(h, w, seed)
        a = on.compute(left, right, context=context)
        b = tm.compute(left, right, context=context)
        assert a.shape == b.shape == (h, w)
        diff = _max_diff(a, b)
        assert diff < TOL_PX, f"{case} at {h}x{w}: max |onnx - torch| = {diff:.2e} px"


def test_a_dynamic_model_traced_where_a_pyramid_level_is_one_column_wide_runs_at_other_widths(tmp_path):
    """The realtime config's coarsest correlation level is one column wide at a 96-px trace:
    the exported graph must keep that level's normalisation symbolic (it once froze it, and the
    model was right at the traced size only: 1-5 px off on a KITTI-sized frame)."""
    from vpp4dc_torch.export import export_onnx

    weights = _weights("raftstereo-realtime.random.pth")
    res = export_onnx("raft-stereo", weights=weights, height=64, width=96, dynamic=True, iters=ITERS,
                      options={"config": "realtime"}, output=tmp_path / "narrow.onnx", verify=False)
    on = create_matcher("onnx", model=str(res.model), threads=2)
    tm = create_matcher("raft-stereo", weights=str(weights), config="realtime", iters=ITERS, device="cpu")
    for (h, w), seed in (((64, 96), 0), ((64, 256), 1)):
        left, right, context = _frames(h, w, seed)
        diff = _max_diff(on.compute(left, right), tm.compute(left, right))
        assert diff < TOL_PX, f"traced at 64x96, run at {h}x{w}: max |onnx - torch| = {diff:.2e} px"


@pytest.mark.parametrize("case", list(CASES))
def test_raw_graph_output_matches_the_torch_module(exported, case):
    """The whole output, sign included (the matchers turn negative values into NaN)."""
    import torch

    path, torch_options = exported(case)
    tm = create_matcher(CASES[case][0], **torch_options)
    module = tm.export_module()
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    g = np.random.default_rng(5)
    for h, w in ((64, 128), (96, 160)):
        feeds = {n: g.uniform(0, 255, (1, 3, h, w)).astype(np.float32) for n in names}
        (raw,) = session.run(["disparity"], feeds)
        with torch.no_grad():
            ref = module(*(torch.from_numpy(feeds[n]) for n in names)).numpy()
        assert raw.shape == ref.shape == (1, 1, h, w)
        diff = float(np.abs(raw - ref).max())
        assert diff < TOL_PX * max(1.0, float(np.abs(ref).max()) / 10), (case, h, w, diff, float(np.abs(ref).max()))


def test_exported_graph_is_clean_and_described(exported):
    path, _ = exported("raft-default")
    proto = onnx.load(str(path))
    assert max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) >= 16
    ops = {n.op_type for n in proto.graph.node}
    assert "GridSample" in ops
    assert not ops & {"ScatterND", "ScatterElements", "If", "Loop"}, ops & {"ScatterND", "ScatterElements", "If", "Loop"}
    meta = {p.key: p.value for p in proto.metadata_props}
    desc = ModelDescription.from_dict(json.loads(meta[METADATA_KEY]))
    side = ModelDescription.from_json(path.with_suffix(".json").read_text())
    assert desc == side
    assert desc.name == "raft-stereo-default" and desc.dynamic and desc.divisor == 32 and desc.context is None
    assert re.search(r"weights raftstereo-default\.random\.pth sha256 [0-9a-f]{64};", desc.source), desc.source
    assert f'"iters": {ITERS}' in desc.source and "/" not in desc.source.split(";")[1]  # a file name, no path
    igev = ModelDescription.from_json(exported("igev")[0].with_suffix(".json").read_text())
    assert "ScatterND" not in {n.op_type for n in onnx.load(str(exported("igev")[0])).graph.node}
    assert igev.name == "igev-stereo"
    ctx = ModelDescription.from_json(exported("raft-context")[0].with_suffix(".json").read_text())
    assert ctx.context == "context" and ctx.pad_mode == "zeros"


def test_cli_export_static_model(tmp_path, capsys):
    weights = _weights("raftstereo-realtime.random.pth")
    out = tmp_path / "rt.onnx"
    rc = main(["export", "raft-stereo", "--config", "realtime", "--weights", str(weights), "--height", "64",
               "--width", "96", "--iters", "2", "-o", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "vpp4dc complete --matcher onnx --model" in text
    # verified after writing; the random weights fail the accuracy checks with torch as well (a note)
    assert "verified: conformance kit" in text and "max difference" in text, text
    assert "inputs: left, right\n" in text
    desc = ModelDescription.from_json(out.with_suffix(".json").read_text())
    assert not desc.dynamic and (desc.height, desc.width) == (64, 96)
    inputs = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"]).get_inputs()
    assert [i.name for i in inputs] == ["left", "right"] and inputs[0].shape[2:] == [64, 96]
    on = create_matcher("onnx", model=str(out))
    tm = create_matcher("raft-stereo", weights=str(weights), config="realtime", iters=2, device="cpu")
    left, right, _ = _frames(50, 90, 2)  # smaller than the model: padded up to 64 x 96
    a, b = on.compute(left, right), tm.compute(left, right)
    assert a.shape == (50, 90)
    # torch pads 50x90 to 64x96 as well (split evenly): the same network input
    assert _max_diff(a, b) < TOL_PX
    # the existing files are kept unless --overwrite
    before = out.read_bytes()
    rc = main(["export", "raft-stereo", "--config", "realtime", "--weights", str(weights), "--height", "64",
               "--width", "96", "-o", str(out)])
    assert rc == 1 and "exists" in capsys.readouterr().err and out.read_bytes() == before


def test_export_errors_name_the_problem(tmp_path):
    from vpp4dc_torch.export import export_onnx

    weights = _weights("raftstereo-default.random.pth")
    with pytest.raises(InputError, match=r"height=70 must be a positive multiple of 32 \(e\.g\. 96\)"):
        export_onnx("raft-stereo", weights=weights, height=70, width=128, output=tmp_path / "a.onnx")
    with pytest.raises(InputError, match="'psmnet' cannot be exported; exportable matchers"):
        export_onnx("psmnet", weights=weights, height=64, width=128, output=tmp_path / "a.onnx")
    with pytest.raises(InputError, match=r"must be a \.onnx file"):
        export_onnx("raft-stereo", weights=weights, height=64, width=128, output=tmp_path / "a.pth")
    with pytest.raises(DataFileError, match="does not exist"):
        export_onnx("raft-stereo", weights=weights, height=64, width=128, output=tmp_path / "no" / "a.onnx")
    with pytest.raises(InputError, match="iters must be an integer >= 1"):
        export_onnx("raft-stereo", weights=weights, height=64, width=128, iters=0, output=tmp_path / "a.onnx")
    assert not list(tmp_path.glob("*.onnx")) and not list(tmp_path.glob(".*part"))
