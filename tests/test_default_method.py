"""The default method (issue 17, "best by default"): the shipped network through the fastest
installed runtime (ONNX Runtime, then torch), else VPP + SGM with a one-line note; explicit
flags always win. Runtimes are made absent by replacing ``create_matcher``, not by uninstalling."""

from __future__ import annotations

import filecmp
import json

import numpy as np
import pytest
from frames import plane_frame_files

from vpp4dc.cli import default_eval_methods, main
from vpp4dc.completion import methods
from vpp4dc.completion.methods import (
    FALLBACK_METHOD,
    SHIPPED_NETWORK,
    MethodSpec,
    choose_method,
    default_method,
)
from vpp4dc.errors import InputError, MissingFileError, PluginError, UnknownNameError
from vpp4dc.matching import registry

REAL_CREATE = registry.create_matcher


def runtimes(monkeypatch, *present):
    """Make ``create_matcher`` build ``onnx`` / ``raft-stereo`` only when named in ``present``
    (as OpenCV's cheap block matcher standing in for the network), raise what a missing runtime raises
    otherwise (other names: the real matchers), and record every call."""
    calls: list[tuple[str, dict]] = []
    absent = {"onnx": MissingFileError("onnx: model file vpp-synth does not exist"),
              "raft-stereo": UnknownNameError("no matcher named 'raft-stereo' is installed")}

    def fake(name, **options):
        calls.append((name, options))
        if name in absent and name not in present:
            raise absent[name]
        if name not in absent:
            return REAL_CREATE(name, **options)
        return REAL_CREATE("bm")

    monkeypatch.setattr(registry, "create_matcher", fake)
    return calls


def test_onnx_runtime_comes_first(monkeypatch):
    calls = runtimes(monkeypatch, "onnx", "raft-stereo")
    choice = default_method()
    assert choice.runtime == "onnx" and choice.note is None
    assert choice.spec == MethodSpec(label="vpp-synth-onnx", kind="vpp", name="onnx",
                                     options={"model": SHIPPED_NETWORK}, pattern="adaptive")
    assert calls == [("onnx", {"model": SHIPPED_NETWORK})]  # torch is not even tried
    assert choice.matcher is not None  # built once, handed on to build_method


def test_torch_when_onnx_is_absent_or_cannot_load_the_shipped_model(monkeypatch):
    calls = runtimes(monkeypatch, "raft-stereo")
    choice = default_method()
    assert choice.runtime == "torch"
    assert choice.note is not None and "onnx: MissingFileError" in choice.note  # installed, no shipped model
    assert choice.spec.name == "raft-stereo" and choice.spec.options == {"weights": SHIPPED_NETWORK}
    assert choice.spec.pattern == "adaptive" and choice.spec.label == "vpp-synth-torch"
    assert [c[0] for c in calls] == ["onnx", "raft-stereo"]


def test_sgm_with_a_one_line_note_when_no_runtime_is_installed(monkeypatch):
    runtimes(monkeypatch)
    choice = default_method()
    assert choice.runtime is None and choice.matcher is None
    assert choice.spec == MethodSpec.parse(FALLBACK_METHOD)
    note = choice.note
    assert note is not None and "\n" not in note
    assert "pip install vpp4dc-onnx" in note and "vpp4dc-torch" in note
    assert "onnx: MissingFileError" in note and "raft-stereo: not installed" in note


def test_a_broken_runtime_falls_through_to_the_next(monkeypatch):
    def fake(name, **options):
        if name == "onnx":
            raise PluginError("onnx: the shipped model has sha256 0000, expected 1111")
        return REAL_CREATE("bm")

    monkeypatch.setattr(registry, "create_matcher", fake)
    choice = default_method()
    assert choice.runtime == "torch"
    assert choice.note is not None and "sha256 0000" in choice.note and "\n" not in choice.note  # not silent


def test_explicit_flags_win_and_are_not_probed(monkeypatch):
    def no_probe(name, **options):
        raise AssertionError(f"the default was probed ({name})")

    monkeypatch.setattr(registry, "create_matcher", no_probe)
    choice = choose_method({"matcher": "bm", "pattern": None})
    assert choice.spec.name == "bm" and choice.spec.pattern == "random" and choice.note is None
    assert choice.reason == "--matcher bm"
    # --matcher-options alone keeps configuring SGM (the former default), with a note
    old = choose_method({"matcher_options": '{"num_disparities": 16}'})
    assert old.spec.name == "sgm" and old.spec.options == {"num_disparities": 16}
    assert old.note is not None and "--matcher sgm" in old.note
    for key in ("weights", "model"):
        with pytest.raises(InputError, match=f"--{key} needs --matcher"):
            choose_method({key: "x"})
    with pytest.raises(InputError, match="direction must be one of"):  # flag errors before the probe
        choose_method({"direction": "up"})


def test_the_other_flags_apply_to_the_default_method(monkeypatch):
    runtimes(monkeypatch, "raft-stereo")
    choice = choose_method({"pattern": "rgb", "seed": 3, "fusion": "linear", "baseline": 0.3}, label="x")
    spec = choice.spec
    assert (spec.name, spec.options, spec.pattern, spec.seed, spec.baseline_m) == \
        ("raft-stereo", {"weights": SHIPPED_NETWORK}, "rgb", 3, 0.3)
    assert spec.fusion == {"method": "linear", "radius": float("inf")} and spec.label == "x"
    assert choose_method({}).spec.pattern == "adaptive"  # the network's own pattern by default
    runtimes(monkeypatch)
    assert choose_method({}).spec.pattern == "random"  # SGM's


@pytest.fixture
def tiny_frame(tmp_path):
    """A 48x80 frame of a slanted plane (3..4 m), f = 100 px, 150 hints, as files."""
    root = tmp_path / "data"
    depth = plane_frame_files(root)["depth"]
    args = ["--image", str(root / "image" / "frame0.png"), "--sparse", str(root / "sparse" / "frame0.png"),
            "--intrinsics", str(root / "intrinsics.txt"), "--baseline", "0.2"]
    return {"root": root, "args": args, "depth": depth}


def test_complete_prints_the_note_once_and_runs_sgm_without_a_runtime(monkeypatch, tiny_frame, tmp_path, capsys):
    runtimes(monkeypatch)
    assert main(["complete", *tiny_frame["args"], "-o", str(tmp_path / "a")]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["method"]["matcher"] == "sgm" and summary["method"]["pattern"] == "random"
    assert [line for line in captured.err.splitlines() if line.strip()] == [default_method().note]
    assert main(["complete", *tiny_frame["args"], "--matcher", "sgm", "-o", str(tmp_path / "b")]) == 0
    assert capsys.readouterr().err == ""  # an explicit matcher: no note


def test_the_default_network_through_torch_end_to_end(monkeypatch, tiny_frame, tmp_path, capsys):
    """The real shipped weights through torch: `complete` without flags equals the explicit
    flags of that method, file for file, and completes the plane."""
    try:
        REAL_CREATE("raft-stereo", weights=SHIPPED_NETWORK)
    except Exception as exc:  # the core-only environment: no torch, no vpp4dc-torch
        pytest.skip(f"the torch runtime of {SHIPPED_NETWORK} is not available here ({type(exc).__name__})")
    monkeypatch.setattr(methods, "DEFAULT_RUNTIMES", tuple(r for r in methods.DEFAULT_RUNTIMES if r[0] == "torch"))
    assert main(["complete", *tiny_frame["args"], "-o", str(tmp_path / "default")]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["method"]["matcher"] == "raft-stereo" and summary["method"]["pattern"] == "adaptive"
    assert "through torch" in summary["method"]["reason"]
    assert main(["complete", *tiny_frame["args"], "--matcher", "raft-stereo", "--weights", SHIPPED_NETWORK,
                 "--pattern", "adaptive", "-o", str(tmp_path / "explicit")]) == 0
    capsys.readouterr()
    for name in ("frame0_depth.png", "frame0_depth.npy"):
        assert filecmp.cmp(tmp_path / "default" / name, tmp_path / "explicit" / name, shallow=False), name
    depth = np.load(tmp_path / "default" / "frame0_depth.npy")
    rel = np.abs(depth - tiny_frame["depth"]) / tiny_frame["depth"]
    assert np.median(rel[depth > 0]) < 0.05 and (depth > 0).mean() > 0.9


def test_the_shipped_onnx_model_is_the_default_when_it_loads():
    try:
        REAL_CREATE("onnx", model=SHIPPED_NETWORK)
    except Exception as exc:
        pytest.skip(f"create_matcher('onnx', model={SHIPPED_NETWORK!r}) is not available yet "
                    f"({type(exc).__name__}: {exc})")
    choice = default_method()
    assert choice.runtime == "onnx" and choice.spec.options == {"model": SHIPPED_NETWORK}
    assert choice.matcher is not None and choice.matcher.info.uses_hints


def test_eval_runs_the_network_beside_sgm_and_never_reuses_another_methods_records(monkeypatch, tiny_frame,
                                                                                    tmp_path, capsys):
    runtimes(monkeypatch)
    _, fallback = default_eval_methods()
    assert [m.label for m in fallback] == ["vpp-sgm-random", "nearest", "linear", "ip_basic"]
    out = tmp_path / "eval"
    args = ["eval", str(tiny_frame["root"]), "--kind", "folder", "--no-images", "--no-report", "-o", str(out)]
    assert main(args) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["computed"] == 4 and set(first["non_hint_mae_m"]) == {m.label for m in fallback}
    runtimes(monkeypatch, "onnx")  # the network's runtime is installed now
    _, network = default_eval_methods()
    assert [m.label for m in network] == ["vpp-synth-onnx", "vpp-sgm-random", "nearest", "linear", "ip_basic"]
    assert main(args) == 0
    second = json.loads(capsys.readouterr().out)
    assert second["computed"] == 1 and second["skipped"] == 4  # only the network ran
    record = json.loads((out / "frames" / "frame0" / "vpp-synth-onnx.json").read_text())
    assert record["spec"]["name"] == "onnx" and record["spec"]["options"] == {"model": SHIPPED_NETWORK}


def test_complete_folder_refuses_to_mix_methods_when_the_default_changes(monkeypatch, tiny_frame, tmp_path, capsys):
    runtimes(monkeypatch)
    out = tmp_path / "all"
    args = ["complete", "--input-folder", str(tiny_frame["root"]), "--kind", "folder", "--baseline", "0.2",
            "-o", str(out)]
    assert main(args) == 0
    assert json.loads((out / "method.json").read_text())["name"] == "sgm"
    runtimes(monkeypatch, "onnx")
    capsys.readouterr()
    assert main(args) == 1
    assert "completed with another method ('sgm'" in capsys.readouterr().err
    assert main(args + ["--overwrite"]) == 0
    assert json.loads((out / "method.json").read_text())["name"] == "onnx"


def test_demo_prints_the_network_beside_sgm_and_interpolation(monkeypatch, capsys):
    pytest.importorskip("skimage", reason="the demo sample ships with scikit-image (vpp4dc[demo])")
    runtimes(monkeypatch, "onnx")
    assert main(["demo", "--json", "--hints", "3000"]) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert list(report["metrics"]) == ["VPP + vpp-synth (onnx, adaptive)", "VPP + sgm (random)",
                                       "nearest interpolation", "linear interpolation"]
    assert report["methods"]["VPP + vpp-synth (onnx, adaptive)"]["matcher"] == "onnx"
    assert captured.err.strip() == ""
    assert main(["demo", "--hints", "3000"]) == 0  # the table form names the network row too
    table = capsys.readouterr().out
    assert "VPP + vpp-synth (onnx, adaptive)" in table and "VPP + sgm (random)" in table


def test_demo_without_a_runtime_prints_the_sgm_rows_and_the_note(monkeypatch, capsys):
    pytest.importorskip("skimage", reason="the demo sample ships with scikit-image (vpp4dc[demo])")
    runtimes(monkeypatch)
    assert main(["demo", "--json", "--hints", "3000"]) == 0
    captured = capsys.readouterr()
    assert list(json.loads(captured.out)["metrics"]) == ["VPP + sgm (random)", "nearest interpolation",
                                                         "linear interpolation"]
    assert [line for line in captured.err.splitlines() if line.strip()] == [default_method().note]


def test_the_default_runs_without_torch_when_onnx_runtime_is_installed(tmp_path):
    """The light path of `make demo`: with torch unimportable, the default is still the network."""
    import subprocess
    import sys
    import textwrap

    try:
        REAL_CREATE("onnx", model=SHIPPED_NETWORK)
    except Exception as exc:
        pytest.skip(f"create_matcher('onnx', model={SHIPPED_NETWORK!r}) is not available ({type(exc).__name__})")
    script = textwrap.dedent("""
        import sys
        class NoTorch:
            def find_spec(self, name, path=None, target=None):
                if name == "torch" or name.startswith("torch."):
                    raise ImportError("torch is blocked in this test")
        sys.meta_path.insert(0, NoTorch())
        from vpp4dc.completion.methods import default_method
        choice = default_method()
        print(choice.runtime, choice.spec.name, choice.spec.pattern, "torch" in sys.modules)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, cwd=tmp_path)
    assert out.stdout.split() == ["onnx", "onnx", "adaptive", "False"], out.stderr
