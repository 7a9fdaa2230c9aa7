from __future__ import annotations

import json

import numpy as np
import pytest

from vpp4dc.datasets.embedded import Sample
from vpp4dc.datasets.hint_sampling import sample_random_hints
from vpp4dc.errors import InputError
from vpp4dc.evaluation.report import write_report
from vpp4dc.evaluation.runner import MethodSpec, evaluate
from vpp4dc.geometry.camera import Intrinsics


def make_samples(n: int, broken: int | None = None) -> list[Sample]:
    out = []
    for i in range(n):
        g = np.random.default_rng(i)
        h, w = 48, 80
        image = g.integers(0, 256, (h, w, 3), dtype=np.uint8)
        depth = np.broadcast_to(3.0 + np.arange(w, dtype=np.float32)[None, :] / w, (h, w)).copy()
        sparse, rec = sample_random_hints(depth, density=0.05, seed=i)
        if broken == i:
            sparse = sparse[:, :-1]  # shape mismatch: this frame must fail, not the run
        out.append(Sample(f"frame{i}", image, sparse, depth, Intrinsics(100, 100, w / 2, h / 2), 0.2, rec))
    return out


def write_user_folder(root, n: int):
    """``n`` frames of :func:`make_samples` in the user layout (image/, gt/, one K); returns ``root``."""
    from vpp4dc.io import write_depth, write_image

    for sample in make_samples(n):
        write_image(root / "image" / f"{sample.name}.png", sample.image)
        write_depth(root / "gt" / f"{sample.name}.png", sample.gt_depth, format="kitti")
    (root / "intrinsics.txt").write_text("100 0 40\n0 100 24\n0 0 1\n")
    return root


METHODS = [
    MethodSpec.parse("nearest"),
    MethodSpec.parse("linear"),
    MethodSpec.parse('{"label": "sgm64", "matcher": "sgm", "options": {"num_disparities": 16}}'),
]


def test_method_parsing():
    assert MethodSpec.parse("ip_basic") == MethodSpec("ip_basic", "baseline", "ip_basic")
    m = MethodSpec.parse("vpp:sgm:adaptive")
    assert (m.kind, m.name, m.pattern, m.label) == ("vpp", "sgm", "adaptive", "vpp-sgm-adaptive")
    m = MethodSpec.parse('{"matcher": "bm", "pattern": "rgb", "baseline_m": 0.3}')
    assert m.kind == "vpp" and m.label == "vpp-bm-rgb" and m.baseline_m == 0.3
    for bad in ("vpp:", "{not json", '{"label": "x"}', '{"name": "a", "colour": 1}', "a:b"):
        with pytest.raises(InputError):
            MethodSpec.parse(bad)


def test_evaluate_writes_records_tables_and_report(tmp_path):
    summary = evaluate(make_samples(2), METHODS, tmp_path, progress=False)
    assert summary.computed == 6 and summary.skipped == 0 and not summary.failures
    agg = json.loads((tmp_path / "metrics.json").read_text())
    assert set(agg) == {"nearest", "linear", "sgm64"}
    for label in agg:
        assert 0 <= agg[label]["non_hint"]["mae"] < 0.5 and agg[label]["all"]["coverage"] == 1.0
    assert agg["linear"]["non_hint"]["mae"] < 0.01  # a plane: exact inside the hull, nearest outside
    rows = (tmp_path / "metrics_frames.csv").read_text().splitlines()
    assert len(rows) == 1 + 6 and rows[0].startswith("frame,method,hints,seconds,all_mae")
    frame = tmp_path / "frames" / "frame0"
    for name in ("rgb.png", "hints.png", "gt.png", "virtual_left.png", "virtual_right.png",
                 "sgm64_depth.png", "nearest_error.png"):
        assert (frame / name).stat().st_size > 0, name
    report = write_report(tmp_path).read_text()
    assert "<table>" in report and 'class="best"' in report and "frames/frame1/linear_depth.png" in report
    assert "random hints from the ground truth" in report


def test_rerun_skips_finished_work_and_an_interrupted_run_loses_nothing(tmp_path):
    samples = make_samples(3)

    def stop_after_first(name: str) -> None:
        if name == "frame0":
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        evaluate(samples, METHODS, tmp_path, progress=False, on_frame=stop_after_first)
    done = sorted(p.name for p in (tmp_path / "frames" / "frame0").glob("*.json"))
    assert done == ["linear.json", "nearest.json", "sgm64.json"]
    before = (tmp_path / "frames" / "frame0" / "sgm64.json").read_text()
    summary = evaluate(samples, METHODS, tmp_path, progress=False)
    assert summary.skipped == 3 and summary.computed == 6
    assert (tmp_path / "frames" / "frame0" / "sgm64.json").read_text() == before
    again = evaluate(samples, METHODS, tmp_path, progress=False)
    assert again.computed == 0 and again.skipped == 9
    assert not list(tmp_path.rglob("*.tmp*"))  # atomic writes leave no temporary files


def test_a_bad_frame_is_recorded_and_the_run_goes_on(tmp_path):
    summary = evaluate(make_samples(3, broken=1), METHODS[:1], tmp_path, progress=False)
    assert list(summary.failures) == ["frame1"]
    assert "InputError" in summary.failures["frame1"]
    assert (tmp_path / "frames" / "frame1" / "error.json").exists()
    assert summary.aggregate["nearest"]["time"]["frames"] == 2.0
    assert "failed" in write_report(tmp_path).read_text()


def test_duplicate_labels_are_refused(tmp_path):
    with pytest.raises(InputError, match="unique"):
        evaluate(make_samples(1), [METHODS[0], METHODS[0]], tmp_path, progress=False)


def test_eval_command_on_a_user_folder(tmp_path, capsys):
    from vpp4dc.cli import main

    root = write_user_folder(tmp_path / "data", 2)
    out = tmp_path / "out"
    args = ["eval", str(root), "--kind", "folder", "--hints", "150", "--method", "nearest",
            "--method", '{"label": "sgm", "matcher": "sgm", "options": {"num_disparities": 16}}', "-o", str(out)]
    assert main(args) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["frames"] == 2 and report["computed"] == 4 and report["failures"] == {}
    assert report["non_hint_mae_m"]["nearest"] < 0.1
    assert (out / "report.html").exists() and (out / "metrics.csv").exists()
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 4


def test_sweeps_write_tables_and_a_curve(tmp_path):
    from vpp4dc.evaluation.sweep import run_sweep

    res = run_sweep("baseline", make_samples(1), tmp_path / "b", options={"num_disparities": 32},
                    baselines=(0.1, 0.2, 0.4), progress=False)
    rows = res["rows"]
    assert [r["baseline_m"] for r in rows] == [0.1, 0.2, 0.4]
    assert min(r["relative_mae"] for r in rows) == 1.0
    assert (tmp_path / "b" / "curve.png").stat().st_size > 0
    assert (tmp_path / "b" / "table.md").read_text().startswith("| method | baseline_m |")
    res = run_sweep("patch", make_samples(1), tmp_path / "p", options={"num_disparities": 16}, sizes=(1, 3),
                    progress=False)
    labels = [r["method"] for r in res["rows"]]
    assert labels == ["random-1x1-pad", "random-1x1-nopad", "adaptive-1x1-pad", "adaptive-1x1-nopad",
                      "random-3x3-pad", "random-3x3-nopad", "adaptive-3x3-pad", "adaptive-3x3-nopad"]
    assert all(np.isfinite(r["mae"]) for r in res["rows"])
    with pytest.raises(InputError, match="sweep"):
        run_sweep("zoom", make_samples(1), tmp_path / "z", progress=False)


def test_killing_a_running_eval_and_rerunning_it_finishes_without_redoing_frames(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time


    root = write_user_folder(tmp_path / "data", 6)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "vpp4dc", "eval", str(root), "--kind", "folder", "--hints", "150",
           "--method", '{"label": "sgm", "matcher": "sgm", "options": {"num_disparities": 192, "mode": "hh"}}',
           "-o", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list(out.glob("frames/*/sgm.json")):
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished = sorted(p.parent.name for p in out.glob("frames/*/sgm.json"))
    assert 1 <= len(finished)
    stamps = {name: os.stat(out / "frames" / name / "sgm.json").st_mtime_ns for name in finished}
    rerun = subprocess.run(cmd, capture_output=True, text=True, check=True)
    report = json.loads(rerun.stdout)
    assert report["frames"] == 6 and report["skipped"] == len(finished) and report["computed"] == 6 - len(finished)
    for name, stamp in stamps.items():  # finished records were not rewritten
        assert os.stat(out / "frames" / name / "sgm.json").st_mtime_ns == stamp
    assert not list(out.rglob("*.tmp*"))


def test_eval_runs_a_grid_of_hint_densities(tmp_path, capsys):
    from vpp4dc.cli import main

    root = write_user_folder(tmp_path / "data", 1)
    assert main(["eval", str(root), "--kind", "folder", "--hints", "50,400", "--method", "nearest",
                 "--no-images", "-o", str(tmp_path / "out")]) == 0
    results = json.loads(capsys.readouterr().out)
    assert [r["hints"] for r in results] == [{"count": 50}, {"count": 400}]
    assert results[1]["non_hint_mae_m"]["nearest"] < results[0]["non_hint_mae_m"]["nearest"]
    assert (tmp_path / "out" / "count-50" / "report.html").exists()
    assert (tmp_path / "out" / "count-400" / "metrics.csv").exists()
    assert main(["eval", str(root), "--kind", "folder", "--hints", "5x", "-o", str(tmp_path / "o")]) == 1
    assert "--hints" in capsys.readouterr().err


def test_weights_of_learned_matchers_are_recorded(tmp_path):
    from vpp4dc.completion.methods import weights_record

    w = tmp_path / "net.pth"
    w.write_bytes(b"0123456789")
    rec = weights_record(str(w))
    assert rec == {"file": "net.pth", "bytes": 10,
                   "sha256": "84d89877f0d4041efb6bf91a16f0248f2fd573e6af05c19f96bedb9f882f7882"}
    assert weights_record(None) is None
    assert weights_record(str(tmp_path / "gone.pth")) == {"file": "gone.pth", "missing": True}
    evaluate(make_samples(1), METHODS[:1], tmp_path / "o", progress=False)
    assert json.loads((tmp_path / "o" / "frames" / "frame0" / "nearest.json").read_text())["weights"] is None


def test_a_rerun_recomputes_records_made_with_other_options_or_another_weights_file(tmp_path):
    import attrs

    from vpp4dc.evaluation.runner import reusable_record

    samples = make_samples(2)
    sgm = METHODS[2]
    evaluate(samples, [sgm], tmp_path, progress=False)
    same = evaluate(samples, [sgm], tmp_path, progress=False)
    assert same.computed == 0 and same.skipped == 2
    changed = attrs.evolve(sgm, options={**sgm.options, "block_size": 7})   # same label, other options
    rerun = evaluate(samples, [changed], tmp_path, progress=False)
    assert rerun.computed == 2 and rerun.skipped == 0
    rec = json.loads((tmp_path / "frames" / "frame0" / f"{sgm.label}.json").read_text())
    assert rec["spec"]["options"]["block_size"] == 7
    assert reusable_record(tmp_path / "frames" / "frame0" / f"{sgm.label}.json", changed) is not None
    # a record of an older version (no determinants) is recomputed: nothing proves its settings
    del rec["determinants"]
    (tmp_path / "frames" / "frame0" / f"{sgm.label}.json").write_text(json.dumps(rec))
    assert reusable_record(tmp_path / "frames" / "frame0" / f"{sgm.label}.json", changed) is None
    # weights: the record names the file's sha256; a changed file makes it stale
    w = tmp_path / "net.pth"
    w.write_bytes(b"first")
    learned = attrs.evolve(sgm, options={**sgm.options, "weights": str(w)})
    path = tmp_path / "rec.json"
    from vpp4dc.completion.methods import weights_record

    from vpp4dc.evaluation.runner import record_determinants

    path.write_text(json.dumps({"spec": learned.as_json(), "weights": weights_record(str(w)), "metrics": {},
                                "determinants": record_determinants(learned)}))
    assert reusable_record(path, learned) is not None
    w.write_bytes(b"second version")
    assert reusable_record(path, learned) is None


class _Batching:
    """Wraps a matcher with a ``compute_batch`` that counts its calls (and can fail on a frame)."""

    def __init__(self, inner, fail_on_mean: float | None = None):
        self.inner, self.calls, self.fail_on_mean = inner, [], fail_on_mean

    @property
    def info(self):
        return self.inner.info

    def compute(self, left, right, *, context=None, hints=None, disparity_range=None):
        if self.fail_on_mean is not None and abs(float(left.mean()) - self.fail_on_mean) < 1e-6:
            raise RuntimeError("this frame breaks the matcher")
        # the inner matcher's info is forwarded, so are the keywords it declares (adapts_range)
        extra = {"disparity_range": disparity_range} if disparity_range is not None else {}
        return self.inner.compute(left, right, context=context, hints=hints, **extra)

    def compute_batch(self, lefts, rights, *, contexts=None, hints=None, disparity_ranges=None):
        self.calls.append(len(lefts))
        return [self.compute(lf, rt, hints=None if hints is None else hints[i],
                             disparity_range=None if disparity_ranges is None else disparity_ranges[i])
                for i, (lf, rt) in enumerate(zip(lefts, rights))]


def _batching_builder(monkeypatch, **kwargs):
    from vpp4dc.completion import methods as methods_module
    from vpp4dc.evaluation import runner

    built = []

    def build(spec):
        method = methods_module.build_method(spec)
        if spec.kind == "vpp":
            method.matcher = _Batching(method.matcher, **kwargs)
            built.append(method.matcher)
        return method

    monkeypatch.setattr(runner, "build_method", build)
    return built


def test_eval_with_a_batch_size_sends_frames_of_one_size_to_compute_batch(tmp_path, monkeypatch):
    single = evaluate(make_samples(4), METHODS, tmp_path / "one", progress=False)
    built = _batching_builder(monkeypatch)
    batched = evaluate(make_samples(4), METHODS, tmp_path / "many", progress=False, batch_size=3)
    assert built[0].calls == [3]  # frames 0-2 together; frame 3 alone goes through compute
    assert batched.computed == single.computed == 12
    for label in ("nearest", "sgm64"):
        for split in ("all", "non_hint"):
            assert batched.aggregate[label][split] == pytest.approx(single.aggregate[label][split], nan_ok=True)
    for f in range(4):
        a = json.loads((tmp_path / "one" / "frames" / f"frame{f}" / "sgm64.json").read_text())
        b = json.loads((tmp_path / "many" / "frames" / f"frame{f}" / "sgm64.json").read_text())
        assert a["metrics"] == b["metrics"]
    with pytest.raises(InputError, match="batch_size"):
        evaluate(make_samples(1), METHODS, tmp_path / "x", progress=False, batch_size=0)


def test_a_frame_that_breaks_a_batch_fails_alone(tmp_path, monkeypatch):
    from vpp4dc.completion.pipeline import Pipeline
    from vpp4dc.geometry.rig import VirtualRig
    from vpp4dc.matching.registry import create_matcher

    samples = make_samples(3)
    s = samples[1]  # the mean of frame 1's virtual left view identifies it inside the matcher
    pipe = Pipeline(rig=VirtualRig(s.intrinsics, baseline=s.baseline), matcher=create_matcher("sgm", num_disparities=16))
    mean = float(pipe.project(s.image, s.sparse_depth).left.mean())
    _batching_builder(monkeypatch, fail_on_mean=mean)
    summary = evaluate(samples, METHODS, tmp_path, progress=False, batch_size=3)
    assert list(summary.failures) == ["frame1"] and "breaks the matcher" in summary.failures["frame1"]
    assert summary.computed == 6  # frames 0 and 2: every method
    assert not (tmp_path / "frames" / "frame1" / "nearest.json").exists()  # a failed frame writes no record
