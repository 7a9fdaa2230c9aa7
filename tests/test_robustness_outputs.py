"""Outputs as one set, one lock discipline per output folder, and folder runs that record their
configuration (issue 16, items 2, 9 and 10)."""

from __future__ import annotations

import errno
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vpp4dc.cli import main
from vpp4dc.completion.methods import MethodSpec, output_paths, outputs_state, write_outputs
from vpp4dc.errors import OutputError
from vpp4dc.evaluation.runner import evaluate
from vpp4dc.io import leftover_temporaries, write_depth, write_image
from vpp4dc.runs.locks import LOCK_NAME, OutputLock, image_lock_name

H, W = 48, 80
FAST = ["--matcher-options", '{"num_disparities": 16}']


def dataset(root: Path, n: int = 3) -> Path:
    """A folder dataset of ``n`` frames ``f0..``: a slanted plane 3..4 m, f = 100 px, 150 hints."""
    g = np.random.default_rng(3)
    depth = np.broadcast_to(3.0 + np.arange(W, dtype=np.float32)[None, :] / W, (H, W)).astype(np.float32)
    for i in range(n):
        sparse = np.zeros_like(depth)
        idx = g.choice(depth.size, 150, replace=False)
        sparse.flat[idx] = depth.flat[idx]
        write_image(root / "image" / f"f{i}.png", g.integers(0, 256, (H, W, 3), dtype=np.uint8))
        write_depth(root / "gt" / f"f{i}.png", depth, format="kitti")
        write_depth(root / "sparse" / f"f{i}.png", sparse, format="kitti")
    (root / "intrinsics.txt").write_text("100 0 40\n0 100 24\n0 0 1\n")
    return root


def folder_args(root: Path, out: Path, *extra: str, matcher: str = "sgm", baseline: str = "0.2") -> list[str]:
    return ["complete", "--input-folder", str(root), "--kind", "folder", "--matcher", matcher, *FAST,
            "--baseline", baseline, "-o", str(out), *extra]


def single_args(root: Path, out: Path, frame: str = "f0", *extra: str) -> list[str]:
    return ["complete", "--image", str(root / "image" / f"{frame}.png"), "--sparse",
            str(root / "sparse" / f"{frame}.png"), "--intrinsics", str(root / "intrinsics.txt"),
            "--matcher", "sgm", *FAST, "--baseline", "0.2", "-o", str(out), *extra]


def snapshot(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.name.endswith((".png", ".npy"))}


def disk_fills_after(monkeypatch, n_ok: int) -> None:
    """``os.fsync`` succeeds ``n_ok`` times, then fails with ENOSPC (as a full disk does)."""
    calls = {"n": 0}
    real = os.fsync

    def fsync(fd):
        calls["n"] += 1
        if calls["n"] > n_ok:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


# =========================================================================== item 2: the run's configuration


def test_folder_rerun_with_another_matcher_refuses_naming_the_difference(tmp_path, capsys):
    root, out = dataset(tmp_path / "data"), tmp_path / "out"
    assert main(folder_args(root, out)) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["method"]["name"] == "sgm" and config["inputs"]["dataset"]["root"] == str(root.resolve())
    assert config["matcher"]["distribution"] == "vpp4dc" and config["vpp4dc"]
    before = snapshot(out)
    capsys.readouterr()
    assert main(folder_args(root, out, matcher="bm")) == 1  # the issue: frames 0-2 sgm, 3-4 bm
    err = capsys.readouterr().err
    assert "completed with another method ('sgm'" in err and 'method.name: "sgm" -> "bm"' in err, err
    assert snapshot(out) == before  # nothing was recomputed or mixed
    assert main(folder_args(root, out, "--overwrite", matcher="bm")) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["computed"] == 3 and summary["skipped"] == 0
    assert json.loads((out / "config.json").read_text())["method"]["name"] == "bm"
    assert json.loads((out / "method.json").read_text())["name"] == "bm"
    assert main(folder_args(root, out, matcher="bm")) == 0  # same configuration: resumes
    assert json.loads(capsys.readouterr().out)["skipped"] == 3


def test_folder_rerun_with_another_baseline_or_dataset_option_refuses(tmp_path, capsys):
    root, out = dataset(tmp_path / "data"), tmp_path / "out"
    assert main(folder_args(root, out)) == 0
    capsys.readouterr()
    assert main(folder_args(root, out, baseline="0.3")) == 1
    err = capsys.readouterr().err
    assert "method.baseline_m: 0.2 -> 0.3" in err and "pass --overwrite" in err, err
    assert main(folder_args(root, out, "--dataset-options", '{"seed": 7}')) == 1
    assert "inputs.dataset.options.seed: 0 -> 7" in capsys.readouterr().err


def test_overwrite_with_a_new_configuration_refuses_to_leave_old_frames_beside_new_ones(tmp_path, capsys):
    root, out = dataset(tmp_path / "data"), tmp_path / "out"
    assert main(folder_args(root, out)) == 0
    capsys.readouterr()
    assert main(folder_args(root, out, "--overwrite", "--limit", "2", matcher="bm")) == 1
    assert "holds 1 frames of another configuration that this run does not recompute (f2)" in capsys.readouterr().err
    assert json.loads((out / "config.json").read_text())["method"]["name"] == "sgm"


def test_overwrite_with_a_new_configuration_drops_old_frames_before_computing(tmp_path, capsys):
    """Interrupted after one frame, a rerun with a new configuration leaves no old frame behind."""
    root, out = dataset(tmp_path / "data"), tmp_path / "out"
    assert main(folder_args(root, out)) == 0
    from vpp4dc.runs.folder import complete_folder

    loaders = __import__("vpp4dc.datasets", fromlist=["open_dataset"]).open_dataset(root, "folder").loaders()

    def stop(name: str) -> None:
        raise KeyboardInterrupt

    spec = MethodSpec(label="complete", kind="vpp", name="bm", options={"num_disparities": 16}, baseline_m=0.2)
    with pytest.raises(KeyboardInterrupt):
        complete_folder(loaders, spec, out, overwrite=True, progress=False, on_frame=stop)
    assert outputs_state(output_paths(out, "f0")) == "complete"
    assert [outputs_state(output_paths(out, f)) for f in ("f1", "f2")] == ["absent", "absent"]
    assert json.loads((out / "config.json").read_text())["method"]["name"] == "bm"


def test_folder_without_a_record_but_with_frames_is_not_resumed_blindly(tmp_path, capsys):
    root, out = dataset(tmp_path / "data"), tmp_path / "out"
    write_outputs(output_paths(out, "f0"), np.full((H, W), 9.0))  # frames of unknown origin
    assert main(folder_args(root, out)) == 1
    assert "config.json: (none, yet 1 frames such as 'f0'" in capsys.readouterr().err
    assert float(np.load(out / "f0_depth.npy").max()) == 9.0


# =========================================================================== item 9: one set per frame


def test_disk_full_under_overwrite_leaves_the_old_set_whole(tmp_path, monkeypatch):
    paths = output_paths(tmp_path, "f")
    write_outputs(paths, np.full((H, W), 2.0))
    before = {k: p.read_bytes() for k, p in paths.items()}
    for n_ok in (0, 1, 2):  # the disk fills at the png, the npy or the preview
        disk_fills_after(monkeypatch, n_ok)
        with pytest.raises(OutputError, match="No space left on device"):
            write_outputs(paths, np.full((H, W), 5.0))
        monkeypatch.undo()
        assert {k: p.read_bytes() for k, p in paths.items()} == before, n_ok
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths.values())


def test_a_failed_rename_puts_the_old_set_back(tmp_path, monkeypatch):
    paths = output_paths(tmp_path, "f")
    write_outputs(paths, np.full((H, W), 2.0))
    before = {k: p.read_bytes() for k, p in paths.items()}
    real = os.replace

    def replace(src, dst):
        if str(dst).endswith("f_depth.npy") and ".old" not in str(src):  # placing the new npy fails
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OutputError, match=r"f_depth.npy: cannot be written"):
        write_outputs(paths, np.full((H, W), 5.0))
    monkeypatch.undo()
    assert {k: p.read_bytes() for k, p in paths.items()} == before
    assert not list(tmp_path.glob(".*"))


def test_disk_full_in_a_single_complete_leaves_nothing_that_blocks_the_rerun(tmp_path, monkeypatch, capsys):
    root, out = dataset(tmp_path / "data", 1), tmp_path / "out"
    disk_fills_after(monkeypatch, 1)  # the png fits, the npy does not
    assert main(single_args(root, out)) == 1
    assert "No space left on device" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == []  # no partial set, no temporary, no lock
    monkeypatch.undo()
    assert main(single_args(root, out)) == 0
    assert outputs_state(output_paths(out, "f0")) == "complete"


KILL_AT = """
import os, sys
from vpp4dc.cli import main
real = os.replace
def replace(src, dst):
    real(src, dst)
    if str(dst).endswith({target!r}):
        os._exit(9)  # killed between two renames of one frame's set
os.replace = replace
sys.exit(main({argv!r}))
"""


def killed_run(argv: list[str], target: str) -> int:
    return subprocess.run([sys.executable, "-c", KILL_AT.format(target=target, argv=argv)],
                          capture_output=True, text=True, timeout=300).returncode


def test_kill_between_renames_is_detected_and_a_single_rerun_recomputes(tmp_path, capsys):
    root, out = dataset(tmp_path / "data", 1), tmp_path / "out"
    assert killed_run(single_args(root, out), "f0_depth.png") == 9
    paths = output_paths(out, "f0")
    assert paths["png"].exists() and not paths["preview"].exists()
    assert outputs_state(paths) == "interrupted"  # the preview's temporary is still there
    assert main(single_args(root, out)) == 0  # no --overwrite needed: the partial set is vpp4dc's
    assert "interrupted earlier run" in capsys.readouterr().err
    assert outputs_state(paths) == "complete" and not list(out.glob(".*.tmp"))
    clean = tmp_path / "clean"
    assert main(single_args(root, clean)) == 0
    assert snapshot(out) == snapshot(clean)


def test_kill_mid_overwrite_never_leaves_a_set_that_looks_complete(tmp_path, capsys):
    root, out = dataset(tmp_path / "data", 3), tmp_path / "out"
    assert main(folder_args(root, out)) == 0
    # the old f1 set is moved aside (preview first), the new png placed, then the run dies
    assert killed_run(folder_args(root, out, "--overwrite"), "f1_depth.png") == 9
    assert not output_paths(out, "f1")["preview"].exists()
    capsys.readouterr()
    assert main(folder_args(root, out)) == 0  # resume: f0 and f2 are whole, f1 is not
    summary = json.loads(capsys.readouterr().out)
    assert summary["computed"] == 1 and summary["skipped"] == 2
    assert not list(out.glob(".*.tmp"))
    clean = tmp_path / "clean"
    assert main(folder_args(root, clean)) == 0
    assert snapshot(out) == snapshot(clean)


def test_partial_set_of_unknown_origin_still_needs_overwrite(tmp_path, capsys):
    root, out = dataset(tmp_path / "data", 1), tmp_path / "out"
    out.mkdir()
    (out / "f0_depth.npy").write_bytes(b"someone else's file")
    assert main(single_args(root, out)) == 1
    assert "f0_depth.npy exists; pass --overwrite" in capsys.readouterr().err
    assert (out / "f0_depth.npy").read_bytes() == b"someone else's file"


def test_leftover_temporaries_are_only_those_of_the_file(tmp_path):
    target = tmp_path / "a_depth.png"
    mine = [tmp_path / ".a_depth.png.0123456789ab.tmp", tmp_path / ".a_depth.png.0123456789ab.old.tmp"]
    other = [tmp_path / ".a_depth.png.x_depth.png.0123456789ab.tmp", tmp_path / ".a_depth.png.tmp"]
    for p in mine + other:
        p.write_text("")
    assert leftover_temporaries(target) == sorted(mine)


# =========================================================================== item 10: one lock discipline


HOLD = ("import sys; from vpp4dc.runs.locks import OutputLock\n"
        "with OutputLock({out!r}, what={what!r}, name={name!r}):\n"
        "    print('held', flush=True); sys.stdin.read()")


class Holder:
    """A real process holding a lock in ``out`` until the block ends."""

    def __init__(self, out: Path, what: str, name: str = LOCK_NAME) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", HOLD.format(out=str(out), what=what, name=name)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def __enter__(self) -> subprocess.Popen:
        assert self.proc.stdout.readline().strip() == "held"
        return self.proc

    def __exit__(self, *exc) -> None:
        self.proc.communicate("", timeout=60)


def test_single_complete_refuses_a_folder_that_a_folder_run_is_writing(tmp_path, capsys):
    root, out = dataset(tmp_path / "data", 1), tmp_path / "out"
    with Holder(out, "vpp4dc complete --input-folder") as holder:
        assert main(single_args(root, out)) == 1
        err = capsys.readouterr().err
        assert f"vpp4dc complete --input-folder (pid {holder.pid}" in err, err
        assert not (out / "f0_depth.png").exists() and not (out / image_lock_name("f0")).exists()
    assert main(single_args(root, out)) == 0


def test_folder_run_and_eval_refuse_while_a_single_complete_holds_an_image(tmp_path, capsys):
    root, out = dataset(tmp_path / "data", 2), tmp_path / "out"
    with Holder(out, "vpp4dc complete f0", image_lock_name("f0")) as holder:
        assert main(folder_args(root, out)) == 1
        err = capsys.readouterr().err
        assert "one image's outputs" in err and f"vpp4dc complete f0 (pid {holder.pid}" in err, err
        assert not (out / LOCK_NAME).exists() and not (out / "config.json").exists()
        with pytest.raises(OutputError, match=rf"vpp4dc complete f0 \(pid {holder.pid}"):
            evaluate([], [MethodSpec.parse("nearest")], out, progress=False)
        assert main(single_args(root, out, "f1")) == 0  # another image still shares the folder
    assert main(folder_args(root, out, "--overwrite")) == 0


def test_a_killed_single_completes_lock_does_not_block_a_folder_run(tmp_path, capsys):
    root, out = dataset(tmp_path / "data", 1), tmp_path / "out"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    out.mkdir()
    (out / image_lock_name("f0")).write_text(json.dumps({"what": "vpp4dc complete f0", "pid": dead.pid,
                                                          "host": socket.gethostname()}))
    assert main(folder_args(root, out)) == 0
    assert main(single_args(root, out, "f0", "--overwrite")) == 0  # and the image's own run takes it over
    assert not list(out.glob(".*.lock"))


RACE = """
import sys, time
from vpp4dc.errors import OutputError
from vpp4dc.runs.locks import OutputLock
out, name, start = sys.argv[1], sys.argv[2], float(sys.argv[3])
while time.time() < start:
    pass
try:
    with OutputLock(out, what="racer", name=name):
        t0 = time.time()
        time.sleep(0.5)
        print("got", t0, time.time(), flush=True)
except OutputError:
    print("refused", flush=True)
"""


def test_folder_and_image_locks_taken_at_once_never_both_succeed(tmp_path):
    import time

    for trial in range(3):
        out = tmp_path / f"out{trial}"
        start = time.time() + 3
        names = [LOCK_NAME, image_lock_name("a"), image_lock_name("b")]
        procs = [subprocess.Popen([sys.executable, "-c", RACE, str(out), n, str(start)], stdout=subprocess.PIPE,
                                  text=True) for n in names]
        got = [p.communicate(timeout=60)[0].split() for p in procs]
        held = [(float(g[1]), float(g[2])) for g in got if g[0] == "got"]
        assert held, got
        if got[0][0] == "got":  # the folder run held it: no image run overlapped it
            folder = held[0]
            assert all(end <= folder[0] or begin >= folder[1] for begin, end in held[1:]), got
        assert not list(out.glob(".*.lock"))


def test_lock_names_other_than_the_two_kinds_are_refused(tmp_path):
    with pytest.raises(ValueError, match="image lock"):
        OutputLock(tmp_path, name="mine.lock")
    assert image_lock_name("a/b") == ".a_b.vpp4dc.lock"


def _folder_lock_file(out: Path, age_s: float) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / LOCK_NAME  # held by this (live) process, as a folder run's would be
    path.write_text(json.dumps({"what": "vpp4dc eval", "pid": os.getpid(), "host": socket.gethostname()}))
    if age_s:
        t = path.stat().st_mtime - age_s
        os.utime(path, (t, t))
    return path


def test_an_image_run_waits_for_a_folder_lock_that_is_giving_itself_up(tmp_path):
    import threading

    out = tmp_path / "out"
    lock = _folder_lock_file(out, 0)
    threading.Timer(0.2, lock.unlink).start()  # the folder run saw an image lock and gave up
    with OutputLock(out, what="vpp4dc complete a", name=image_lock_name("a")):
        assert not lock.exists()


def test_an_image_run_refuses_a_folder_lock_that_stays(tmp_path):
    out = tmp_path / "out"
    _folder_lock_file(out, 0)  # young, but it stays: the folder run did not see the image lock
    with pytest.raises(OutputError, match="vpp4dc eval"):
        OutputLock(out, what="vpp4dc complete a", name=image_lock_name("a")).acquire()
    assert not (out / image_lock_name("a")).exists()
    _folder_lock_file(out, 30)  # an old folder lock: a running folder run, refused at once
    with pytest.raises(OutputError, match="vpp4dc eval"):
        OutputLock(out, what="vpp4dc complete a", name=image_lock_name("a")).acquire()
