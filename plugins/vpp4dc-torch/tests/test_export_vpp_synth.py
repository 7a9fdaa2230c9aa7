"""`vpp4dc export raft-stereo --weights TAG --dynamic` for every shipped tag (vpp-synth,
vpp-synth-v2): faithful (hints + context inputs), verified, equal to the ONNX model shipped in
vpp4dc-onnx, and equal to torch on a KITTI frame.

One export per tag for the whole module (a minute on a busy 2-core machine), at 64 x 96.
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")
pytest.importorskip("onnxruntime", reason="needs onnxruntime (the vpp4dc-onnx plugin) to run exported models")
pytest.importorskip("onnx", reason="needs the onnx package (vpp4dc-torch[export])")

from vpp4dc.cli import main  # noqa: E402
from vpp4dc.errors import InputError, PluginError  # noqa: E402
from vpp4dc.matching.registry import create_matcher  # noqa: E402
from vpp4dc.testing import CHECKS  # noqa: E402

SHARED = Path(__file__).resolve().parents[3].parent / "shared"
KITTI = SHARED / "data" / "kitti_dc" / "metric3d_kitti_demo_0000000005"


def _run(argv: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(argv)
    return rc, out.getvalue()


@pytest.fixture(scope="module", params=["vpp-synth", "vpp-synth-v2"])
def tag(request: pytest.FixtureRequest) -> str:
    """A shipped tag: the torch weights and the ONNX model of that name."""
    return str(request.param)


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory, tag: str) -> tuple[Path, str]:
    """The CLI export of the shipped tag (verified by the command itself) and its output."""
    from vpp4dc_onnx.shipped import get_model

    entry = get_model(tag)
    assert entry is not None, f"{tag}: no ONNX model shipped in vpp4dc-onnx"
    path = tmp_path_factory.mktemp(tag) / "x.onnx"
    rc, text = _run(["export", *entry.export, "-o", str(path)])
    assert rc == 0, text
    return path, text


def _options(tag: str) -> dict[str, object]:
    from vpp4dc_torch.pretrained import get_weights

    entry = get_weights("raft-stereo", tag)
    assert entry is not None
    return dict(entry.options)


def test_export_of_the_shipped_tag_is_faithful_and_verified(exported, tag):
    path, text = exported
    init, iters = _options(tag)["init"], _options(tag)["iters"]
    assert f"conformance kit {len(CHECKS)}/{len(CHECKS)} checks passed" in text
    assert f"inputs: left, right, context, hints (hints filled by {init} interpolation)" in text
    umask = os.umask(0)
    os.umask(umask)
    for p in (path, path.with_suffix(".json")):
        assert p.stat().st_mode & 0o777 == 0o666 & ~umask, oct(p.stat().st_mode)  # not mkstemp's 0600
    on = create_matcher("onnx", model=str(path))
    assert on.info.uses_hints and on.info.uses_context
    d = on.description
    assert (d.hints, d.hints_init, d.context, d.pad_mode) == ("hints", init, "context", "zeros")
    assert '"init_from_hints": true' in d.source and f'"iters": {iters}' in d.source


def test_the_exported_model_passes_test_matcher(exported):
    path, _ = exported
    rc, text = _run(["test-matcher", "onnx", "--options", f'{{"model": "{path}"}}'])
    assert rc == 0, text
    statuses = {line.split()[0]: line.split()[1] for line in text.splitlines()[1:len(CHECKS) + 1]}
    assert statuses == {name: "pass" for name in CHECKS}, text  # every check ran and passed (none skipped)


def test_the_shipped_onnx_file_is_an_export_of_the_shipped_safetensors(exported, tag):
    from vpp4dc_onnx.shipped import get_model

    from vpp4dc_torch.export import max_disparity_difference

    entry = get_model(tag)
    assert entry is not None
    path, _ = exported
    if path.read_bytes() == entry.path.read_bytes():  # the export is deterministic for one torch version
        return
    g = np.random.default_rng(3)
    left = g.uniform(0, 255, (64, 96, 3)).astype(np.float32)
    kw = dict(context=g.uniform(0, 255, (64, 96, 3)).astype(np.float32),
              hints=np.where(g.random((64, 96)) < 0.05, 6.0, np.nan).astype(np.float32))
    a, b = (create_matcher("onnx", model=m).compute(left, np.roll(left, -6, axis=1), **kw)
            for m in (str(path), tag))
    diff = max_disparity_difference(a, b)
    assert diff <= 1e-4, f"shipped ONNX differs from an export by {diff:.2e} px: run plugins/vpp4dc-torch/tools/ship_onnx.py"


def test_verification_catches_a_model_that_disagrees_with_torch(exported, tag):
    from vpp4dc_torch.export import verify_export

    path, _ = exported
    # not what was exported: fewer iterations (v1), the other start (v2: its refinement settles
    # within two iterations on the comparison frames, so fewer iterations change < 1e-3 px)
    other = {"iters": 2} if tag == "vpp-synth" else {"init": "nearest"}
    fewer = create_matcher("raft-stereo", weights=tag, device="cpu", **other)
    with pytest.raises(PluginError, match=r"ONNX Runtime and torch disagree on a \d+x\d+ frame by up to"):
        verify_export(path, fewer)


def test_a_failed_verification_removes_the_files(tmp_path, monkeypatch):
    from vpp4dc_torch import export

    def disagree(model, torch_matcher, *, tolerance_px):
        raise PluginError("export: ONNX Runtime and torch disagree (simulated)")

    monkeypatch.setattr(export, "verify_export", disagree)
    out = tmp_path / "bad.onnx"
    with pytest.raises(PluginError, match="simulated"):
        export.export_onnx("raft-stereo", weights="vpp-synth", height=32, width=64, iters=1, output=out)
    assert not list(tmp_path.iterdir())


def test_export_refuses_what_it_cannot_represent(tmp_path):
    from vpp4dc_torch.export import export_onnx

    with pytest.raises(InputError, match=r"option mixed_precision=True cannot be represented in an ONNX graph"):
        export_onnx("raft-stereo", weights="vpp-synth", height=64, width=96, output=tmp_path / "a.onnx",
                    options={"mixed_precision": True})
    with pytest.raises(InputError, match=r"weights='vpp-synth' were trained with init_from_hints=True"):
        export_onnx("raft-stereo", weights="vpp-synth", height=64, width=96, output=tmp_path / "a.onnx",
                    options={"init_from_hints": False})
    assert not list(tmp_path.iterdir())


def _kitti_inputs(folder: Path) -> list[str]:
    """The KITTI frame cut to its bottom 352 rows (as the benchmark crop) and the 480 columns
    around its principal point (to keep CI short), 5 % of its ground truth as hints: the CLI arguments."""
    from vpp4dc.datasets.hint_sampling import sample_random_hints
    from vpp4dc.io import read_depth, read_image, write_depth, write_image

    rgb = read_image(KITTI / "image.png")
    gt = read_depth(KITTI / "groundtruth_depth.png")
    k = np.loadtxt(KITTI / "intrinsics.txt").reshape(3, 3)
    top, left = rgb.shape[0] - 352, int(round(k[0, 2])) - 240
    write_image(folder / "image.png", rgb[top:, left:left + 480])
    sparse, _ = sample_random_hints(gt[top:, left:left + 480], density=0.05, seed=0)
    write_depth(folder / "sparse.png", sparse, format="kitti")
    return ["--image", str(folder / "image.png"), "--sparse", str(folder / "sparse.png"), "--intrinsics",
            f"{k[0, 0]},{k[1, 1]},{k[0, 2] - left},{k[1, 2] - top}", "--baseline", "0.54", "--pattern", "adaptive"]


@pytest.mark.skipif(not KITTI.is_dir(), reason=f"needs the shared KITTI frame ../shared/data/kitti_dc/{KITTI.name} "
                                               "(not present here)")
def test_onnx_agrees_with_torch_on_a_kitti_frame(exported, tag, tmp_path):
    """`vpp4dc complete` with the shipped ONNX model, with the fresh export and with torch."""
    args = _kitti_inputs(tmp_path)
    runs = {"onnx-tag": ["--matcher", "onnx", "--model", tag],
            "onnx-export": ["--matcher", "onnx", "--model", str(exported[0])],
            "torch": ["--matcher", "raft-stereo", "--weights", tag]}
    depth = {}
    for name, extra in runs.items():
        rc, text = _run(["complete", *args, *extra, "-o", str(tmp_path / name)])
        assert rc == 0, text
        depth[name] = np.load(tmp_path / name / "image_depth.npy")
    fb = 707.049 * 0.54  # px m: the rig's focal length times the virtual baseline
    ref = depth["torch"]
    valid = np.isfinite(ref) & (ref > 0)
    assert valid.mean() > 0.9
    for name in ("onnx-tag", "onnx-export"):
        other = depth[name]
        assert np.array_equal(valid, np.isfinite(other) & (other > 0)), f"{name}: other valid pixels than torch"
        diff = float(np.abs(fb / other[valid] - fb / ref[valid]).max())
        assert diff <= 1e-3, f"{name}: max disparity difference {diff:.2e} px against torch"
        np.testing.assert_allclose(other[valid], ref[valid], rtol=1e-4)
