"""Executors (issue 8): local, processes and Ray give the same bytes; runs resume and survive bad frames."""

from __future__ import annotations

import filecmp
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import attrs
import numpy as np
import pytest

from vpp4dc.runs.folder import complete_folder
from vpp4dc.cli import main
from vpp4dc.datasets import open_dataset
from vpp4dc.errors import InputError, PluginError
from vpp4dc.evaluation.runner import MethodSpec, evaluate
from vpp4dc.runs.executors import LocalExecutor, ProcessExecutor, WorkerFailure, make_executor
from vpp4dc.io import read_depth, write_depth, write_image

SGM = '{"label": "sgm", "matcher": "sgm", "options": {"num_disparities": 16}}'
K_TEXT = "100 0 40\n0 100 24\n0 0 1\n"


def make_folder(root: Path, n: int = 6, *, corrupt: str | None = "frame3", size: tuple[int, int] = (48, 80)) -> Path:
    """A user-layout dataset: n textured frames of a slanted plane, sparse/ and gt/ depth,
    one shared K; the image of ``corrupt`` is truncated."""
    h, w = size
    for i in range(n):
        g = np.random.default_rng(i)
        image = g.integers(0, 256, (h, w, 3), dtype=np.uint8)
        depth = np.broadcast_to(3.0 + i * 0.1 + np.arange(w, dtype=np.float32)[None, :] / w, (h, w)).astype(np.float32)
        sparse = np.zeros_like(depth)
        idx = g.choice(depth.size, 150, replace=False)
        sparse.flat[idx] = depth.flat[idx]
        write_image(root / "image" / f"frame{i}.png", image)
        write_depth(root / "gt" / f"frame{i}.png", depth, format="kitti")
        write_depth(root / "sparse" / f"frame{i}.png", sparse, format="kitti")
    (root / "intrinsics.txt").write_text(K_TEXT)
    if corrupt is not None:
        p = root / "image" / f"{corrupt}.png"
        p.write_bytes(p.read_bytes()[:100])
    return root


TIMINGS = ("seconds", "cpu_seconds")


def _untimed(value):
    """A JSON value without its timing entries (they differ from run to run)."""
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if k not in TIMINGS}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


def _untimed_csv(text: str) -> list[list[str]]:
    rows = [line.split(",") for line in text.splitlines()]
    keep = [i for i, name in enumerate(rows[0]) if name not in TIMINGS]
    return [[row[i] for i in keep] for row in rows]


def differing_files(a: Path, b: Path) -> list[str]:
    """Outputs under ``a`` missing or different under ``b`` (records and tables without their timings)."""
    diffs = []
    compared = 0
    for f in sorted(a.rglob("*")):
        rel = f.relative_to(a)
        if not f.is_file() or f.name.startswith(".") or f.name in ("summary.json", "run.json", "report.html"):
            continue
        g = b / rel
        compared += 1
        if not g.is_file():
            diffs.append(f"{rel} missing")
        elif f.suffix == ".json":
            if _untimed(json.loads(f.read_text())) != _untimed(json.loads(g.read_text())):
                diffs.append(str(rel))
        elif f.suffix == ".csv":
            if _untimed_csv(f.read_text()) != _untimed_csv(g.read_text()):
                diffs.append(str(rel))
        elif not filecmp.cmp(f, g, shallow=False):
            diffs.append(str(rel))
    assert compared > 10, "nothing to compare"
    return diffs


def run_both_commands(root: Path, out: Path, *extra: str) -> tuple[dict, dict]:
    """``vpp4dc complete --input-folder`` and ``vpp4dc eval --save-depth`` with ``extra`` options."""
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["complete", "--input-folder", str(root), "--kind", "folder", "--matcher-options",
                     '{"num_disparities": 16}', "--baseline", "0.2", "-o", str(out / "complete"), *extra]) == 0
    completed = json.loads(buf.getvalue())
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["eval", str(root), "--kind", "folder", "--method", SGM, "--method", "nearest", "--save-depth",
                     "--no-report", "-o", str(out / "eval"), *extra]) == 0
    return completed, json.loads(buf.getvalue())


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    """The local executor's outputs on the synthetic folder (the reference the others must match)."""
    base = tmp_path_factory.mktemp("reference")
    root = make_folder(base / "data")
    completed, evaluated = run_both_commands(root, base / "local")
    return {"root": root, "out": base / "local", "complete": completed, "eval": evaluated}


def test_local_folder_run_completes_the_good_frames_and_reports_the_corrupt_one(reference):
    done, ev = reference["complete"], reference["eval"]
    assert done["frames"] == 6 and done["computed"] == 5 and done["skipped"] == 0
    assert list(done["failures"]) == ["frame3"] and "cannot be decoded" in done["failures"]["frame3"]
    out = reference["out"] / "complete"
    assert "cannot be decoded" in json.loads((out / "frame3_error.json").read_text())["error"]
    assert json.loads((out / "summary.json").read_text())["failures"] == done["failures"]
    depth = np.load(out / "frame0_depth.npy")
    assert depth.shape == (48, 80) and depth.dtype == np.float32
    kitti = read_depth(out / "frame0_depth.png", format="kitti")
    assert np.abs(kitti - depth).max() <= 1 / 256  # the PNG holds the same depth at 1/256 m
    gt = read_depth(reference["root"] / "gt" / "frame0.png", format="kitti")
    assert np.median(np.abs(depth[depth > 0] - gt[depth > 0])) < 0.1
    assert ev["computed"] == 10 and list(ev["failures"]) == ["frame3"]
    assert (reference["out"] / "eval" / "depth" / "sgm" / "frame5.png").is_file()
    assert (reference["out"] / "eval" / "depth" / "nearest" / "frame5.npy").is_file()


def test_folder_mode_gives_what_the_single_image_command_gives(reference, tmp_path, capsys):
    root = reference["root"]
    (tmp_path / "K.txt").write_text(K_TEXT)
    assert main(["complete", "--image", str(root / "image" / "frame2.png"), "--sparse", str(root / "sparse" / "frame2.png"),
                 "--intrinsics", str(tmp_path / "K.txt"), "--baseline", "0.2",
                 "--matcher-options", '{"num_disparities": 16}', "-o", str(tmp_path / "one")]) == 0
    capsys.readouterr()
    for suffix in ("_depth.png", "_depth.npy", "_depth_color.png"):
        assert filecmp.cmp(tmp_path / "one" / f"frame2{suffix}", reference["out"] / "complete" / f"frame2{suffix}",
                           shallow=False), suffix


def test_processes_executor_writes_byte_identical_outputs(reference, tmp_path):
    done, ev = run_both_commands(reference["root"], tmp_path, "--executor", "processes", "--workers", "2")
    assert done["executor"] == "processes x2" and done["computed"] == 5
    assert done["failures"] == reference["complete"]["failures"]
    assert ev["failures"] == reference["eval"]["failures"] and ev["computed"] == 10
    assert ev["non_hint_mae_m"] == reference["eval"]["non_hint_mae_m"]
    assert differing_files(reference["out"], tmp_path) == []


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance (2 CPUs) for every Ray test of this module."""
    ray = pytest.importorskip("ray", reason="the 'ray' extra is not installed (pip install 'vpp4dc[ray]')")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield ray
    ray.shutdown()


def test_ray_executor_writes_byte_identical_outputs(local_ray, reference, tmp_path):
    done, ev = run_both_commands(reference["root"], tmp_path, "--executor", "ray", "--workers", "2")
    assert done["executor"] == "ray x2" and done["computed"] == 5
    assert done["failures"] == reference["complete"]["failures"]
    assert ev["failures"] == reference["eval"]["failures"] and ev["computed"] == 10
    assert differing_files(reference["out"], tmp_path) == []
    assert local_ray.is_initialized()  # an instance the run did not start is left running


def test_ray_executor_batches_and_resumes(local_ray, reference, tmp_path):
    from vpp4dc.runs.executors.ray_executor import RayExecutor

    method = MethodSpec.parse(SGM)
    loaders = open_dataset(reference["root"], "folder").loaders()
    stop_after = []

    def interrupt(name: str) -> None:
        stop_after.append(name)
        if len(stop_after) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        complete_folder(loaders, method, tmp_path, executor=RayExecutor(2, batch_size=3), progress=False,
                        on_frame=interrupt)
    finished = sorted(f for f in stop_after if (tmp_path / f"{f}_depth_color.png").exists())
    assert finished
    stamps = {f: os.stat(tmp_path / f"{f}_depth.npy").st_mtime_ns for f in finished}
    summary = complete_folder(loaders, method, tmp_path, executor=RayExecutor(2, batch_size=3), progress=False)
    assert summary.skipped >= len(finished) and summary.computed + summary.skipped == 5
    for f, stamp in stamps.items():
        assert os.stat(tmp_path / f"{f}_depth.npy").st_mtime_ns == stamp
    assert list(summary.failures) == ["frame3"]


def test_an_interrupted_parallel_eval_resumes_without_redoing_frames(reference, tmp_path):
    methods = [MethodSpec.parse(SGM)]
    dataset = open_dataset(reference["root"], "folder")
    seen: list[str] = []

    def interrupt(name: str) -> None:
        seen.append(name)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        evaluate(dataset, methods, tmp_path, progress=False, executor="processes", workers=2, on_frame=interrupt)
    finished = sorted(p.parent.name for p in tmp_path.glob("frames/*/sgm.json"))
    assert len(finished) >= 1
    stamps = {f: os.stat(tmp_path / "frames" / f / "sgm.json").st_mtime_ns for f in finished}
    summary = evaluate(dataset, methods, tmp_path, progress=False, executor="processes", workers=2)
    assert summary.skipped == len(finished) and summary.computed == 5 - len(finished)
    assert list(summary.failures) == ["frame3"]
    for f, stamp in stamps.items():
        assert os.stat(tmp_path / "frames" / f / "sgm.json").st_mtime_ns == stamp
    assert not (tmp_path / ".vpp4dc.lock").exists()


def test_killing_a_parallel_complete_run_and_rerunning_it_finishes_without_redoing_frames(tmp_path):
    root = make_folder(tmp_path / "data", n=8, corrupt=None, size=(96, 160))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "vpp4dc", "complete", "--input-folder", str(root), "--kind", "folder",
           "--baseline", "0.2", "--matcher-options", '{"num_disparities": 192, "mode": "hh"}',
           "--executor", "processes", "--workers", "2", "-o", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob("*_depth_color.png")):
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its worker processes, mid-run
    proc.wait()
    time.sleep(0.2)
    finished = sorted(p.name[: -len("_depth_color.png")] for p in out.glob("*_depth_color.png"))
    assert 1 <= len(finished)
    stamps = {f: os.stat(out / f"{f}_depth.npy").st_mtime_ns for f in finished}
    rerun = subprocess.run(cmd, capture_output=True, text=True, check=True)
    report = json.loads(rerun.stdout)
    assert report["frames"] == 8 and report["skipped"] == len(finished) and report["computed"] == 8 - len(finished)
    assert report["failures"] == {}
    for f, stamp in stamps.items():  # finished frames were not rewritten
        assert os.stat(out / f"{f}_depth.npy").st_mtime_ns == stamp
    assert len(list(out.glob("*_depth.png"))) == 8 and not list(out.glob(".*.tmp"))
    assert "frames/s" in rerun.stderr  # the progress line and the throughput line


@attrs.frozen
class _DieOn:
    """A task whose worker process dies (os._exit) on one item: a crash, not an exception."""

    victim: int

    def setup(self):
        return self._run

    def _run(self, item: int) -> int:
        if item == self.victim:
            os._exit(3)
        return item * item


def test_a_worker_process_that_dies_fails_its_frames_and_the_run_goes_on():
    results = dict(ProcessExecutor(2).map(_DieOn(victim=3), list(range(8))))
    assert sorted(results) == list(range(8))
    assert isinstance(results[3], WorkerFailure) and "BrokenProcessPool" in results[3].error
    ok = {i: r for i, r in results.items() if not isinstance(r, WorkerFailure)}
    assert all(r == i * i for i, r in ok.items()) and len(ok) >= 8 - 4  # at most the frames in flight are lost


def test_local_executor_yields_in_order():
    assert list(LocalExecutor().map(_DieOn(victim=-1), [3, 1, 2])) == [(0, 9), (1, 1), (2, 4)]


def test_executor_options_are_checked():
    with pytest.raises(InputError, match="executor: expected one of"):
        make_executor("threads")
    with pytest.raises(InputError, match="--workers and --address need"):
        make_executor("local", workers=2)
    with pytest.raises(InputError, match="workers: must be an integer >= 1"):
        make_executor("processes", workers=0)
    with pytest.raises(InputError, match="--address applies to --executor ray only"):
        make_executor("processes", address="auto")


def test_ray_executor_without_ray_says_how_to_install_it(monkeypatch):
    from vpp4dc.runs.executors.ray_executor import RayExecutor

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(PluginError, match=r"pip install 'vpp4dc\[ray\]'"):
        list(RayExecutor(2).map(_DieOn(victim=-1), [1]))
    with pytest.raises(InputError, match="--address"):
        RayExecutor(2, address="somewhere")


def test_complete_cli_refuses_mixed_or_missing_inputs(reference, tmp_path, capsys):
    root = reference["root"]
    assert main(["complete", "--input-folder", str(root), "--image", "x.png", "-o", str(tmp_path / "a")]) == 1
    assert "--image apply to a single --image only" in capsys.readouterr().err
    assert main(["complete", "-o", str(tmp_path / "b")]) == 1
    assert "give --image" in capsys.readouterr().err
    assert main(["complete", "--image", str(root / "image" / "frame0.png"), "--sparse", "s.png", "--focal", "100",
                 "-o", str(tmp_path / "c")]) == 1
    assert "--baseline" in capsys.readouterr().err
    assert main(["complete", "--image", str(root / "image" / "frame0.png"), "--sparse", "s.png", "--focal", "100",
                 "--baseline", "0.1", "--executor", "processes", "-o", str(tmp_path / "d")]) == 1
    assert "apply to --input-folder runs" in capsys.readouterr().err
    assert main(["complete", "--image", str(root / "image" / "frame0.png"), "--sparse", "s.png", "--focal", "100",
                 "--baseline", "0.1", "--limit", "3", "-o", str(tmp_path / "e")]) == 1
    assert "--limit apply to --input-folder runs" in capsys.readouterr().err
    assert main(["complete", "--input-folder", str(root), "--kind", "folder", "-o", str(root / "out")]) == 1
    assert "inside the input" in capsys.readouterr().err


def test_the_core_imports_neither_ray_nor_torch():
    code = ("import sys, vpp4dc.runs.executors, vpp4dc.runs.folder, vpp4dc.cli, vpp4dc.evaluation.runner; "
            "print(sorted(m for m in ('ray', 'torch', 'onnxruntime') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# --------------------------------------------------------------------------- issue 16 item 11

_SLEEPER = '''
import os, time
from pathlib import Path


class Sleep:
    """Each worker writes its PID into a folder at setup, then every item sleeps for minutes."""

    def __init__(self, folder):
        self.folder = folder

    def setup(self):
        (Path(self.folder) / str(os.getpid())).write_text("")
        return self.run

    def run(self, item):
        time.sleep(600)
        return item
'''

_DRIVER = ("import sys; from sleeper import Sleep; from vpp4dc.runs.executors import ProcessExecutor; "
           "print('started', flush=True); [None for _ in ProcessExecutor(2).map(Sleep(sys.argv[1]), list(range(8)))]")


def _session_alive(sid: int) -> list[int]:
    """PIDs of live (not zombie) processes in session ``sid``."""
    alive = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # state ppid pgrp session ...
        if int(fields[3]) == sid and fields[0] not in ("Z", "X"):
            alive.append(int(entry.name))
    return alive


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_killing_only_the_driver_leaves_no_worker_or_resource_tracker_running(tmp_path, sig):
    # issue 16 item 11: the old test kills the whole process group; a scheduler or the OOM killer
    # kills the driver's PID alone, which left the spawn workers and the resource tracker running
    (tmp_path / "sleeper.py").write_text(_SLEEPER)
    pids = tmp_path / "pids"
    pids.mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", _DRIVER, str(pids)], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, start_new_session=True, env=env)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(list(pids.iterdir())) < 2:
            time.sleep(0.05)
        assert len(list(pids.iterdir())) == 2, "the workers did not start"
        assert len(_session_alive(proc.pid)) >= 3  # driver, 2 workers (and the resource tracker)
        os.kill(proc.pid, sig)  # the driver alone
        proc.wait(timeout=10)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and _session_alive(proc.pid):
            time.sleep(0.1)
        assert _session_alive(proc.pid) == [], "processes outlived the killed driver"
        assert proc.stdout is not None and proc.stdout.read() == b"started\n"  # EOF: nobody holds stdout
    finally:
        for pid in _session_alive(proc.pid):  # only what this test started
            os.kill(pid, signal.SIGKILL)
        if proc.stdout is not None:
            proc.stdout.close()
