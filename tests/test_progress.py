"""Progress output: a tqdm bar on a terminal, plain periodic lines elsewhere (no carriage
returns in a log), resumed runs say what they skipped, ``--quiet`` silences it."""

from __future__ import annotations

import io

import numpy as np
import pytest

from vpp4dc.cli import main
from vpp4dc.datasets.embedded import Sample
from vpp4dc.datasets.hint_sampling import sample_random_hints
from vpp4dc.evaluation.runner import MethodSpec, evaluate
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.runs.progress import Progress


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def samples(n: int) -> list[Sample]:
    out = []
    for i in range(n):
        h, w = 24, 40
        image = np.random.default_rng(i).integers(0, 256, (h, w, 3), dtype=np.uint8)
        depth = np.broadcast_to(3.0 + np.arange(w, dtype=np.float32)[None, :] / w, (h, w)).copy()
        sparse, rec = sample_random_hints(depth, density=0.05, seed=i)
        out.append(Sample(f"f{i}", image, sparse, depth, Intrinsics(50, 50, w / 2, h / 2), 0.2, rec))
    return out


def write_folder(root, n: int):
    from vpp4dc.io import write_depth, write_image

    for s in samples(n):
        write_image(root / "image" / f"{s.name}.png", s.image)
        write_depth(root / "gt" / f"{s.name}.png", s.gt_depth, format="kitti")
    (root / "intrinsics.txt").write_text("50 0 20\n0 50 12\n0 0 1\n")
    return root


def test_plain_lines_off_a_terminal_are_periodic_and_have_no_carriage_return():
    stream = io.StringIO()
    bar = Progress(5, label="eval (local)", stream=stream, interval=3600)
    for i in range(5):
        bar.step(f"frame{i}")
    line = bar.close()
    text = stream.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    # the first frame, the last frame (interval not reached in between), the throughput line
    assert lines[0].startswith("eval (local): 1/5 frames (20%)") and lines[0].endswith("[frame0]")
    assert lines[1].startswith("eval (local): 5/5 frames (100%)") and "[frame4]" in lines[1]
    assert lines[2] == line and line.startswith("eval (local): 5 frames in ") and len(lines) == 3


def test_plain_lines_come_every_interval(monkeypatch):
    import vpp4dc.runs.progress as progress

    clock = iter(float(t) for t in range(100))
    monkeypatch.setattr(progress.time, "perf_counter", lambda: next(clock))
    stream = io.StringIO()
    bar = Progress(None, label="complete", stream=stream, interval=2.5)  # start at t=0
    for _ in range(6):  # steps at t = 1..6: lines at 1 (first), 4, then nothing until 6.5
        bar.step()
    assert [ln.split(",")[0] for ln in stream.getvalue().splitlines()] == ["complete: 1 frames", "complete: 4 frames"]


def test_a_terminal_gets_a_tqdm_bar():
    stream = Terminal()
    bar = Progress(3, label="eval (local)", stream=stream)
    for i in range(3):
        bar.step(f"frame{i}")
    bar.close()
    text = stream.getvalue()
    assert "\r" in text and "0/3 [" in text and "frame/s" in text  # tqdm's bar (unit "frame"), redrawn in place
    assert text.rstrip().splitlines()[-1].startswith("eval (local): 3 frames in ")


def test_a_resumed_run_says_how_many_frames_it_skipped():
    stream = io.StringIO()
    bar = Progress(1, label="eval (local)", stream=stream, skipped=4)
    bar.step()
    line = bar.close()
    first = stream.getvalue().splitlines()[0]
    assert first == "eval (local): resuming: 4 frame(s) already done, skipped; 1 to compute"
    assert line.endswith("; 4 skipped (done before)")


def test_evaluate_progress_is_plain_and_a_rerun_reports_the_skipped_frames(tmp_path, capsys):
    methods = [MethodSpec.parse("nearest")]
    evaluate(samples(3), methods, tmp_path, images=False)
    first = capsys.readouterr().err
    assert "\r" not in first and "3/3 frames" in first and "resuming" not in first
    evaluate(samples(3), methods, tmp_path, images=False)
    again = capsys.readouterr().err
    assert "resuming: 3 frame(s) already done, skipped; 0 to compute" in again


@pytest.mark.parametrize("command", ["eval", "complete"])
def test_quiet_silences_progress(tmp_path, capsys, command):
    data = write_folder(tmp_path / "data", 2)

    def run(out, *extra):
        if command == "eval":
            argv = ["eval", str(data), "--method", "nearest", "--no-images", "-o", str(out), *extra]
        else:
            argv = ["complete", "--input-folder", str(data), "--method", "nearest", "-o", str(out), *extra]
        assert main(argv) == 0
        return capsys.readouterr().err

    loud = run(tmp_path / "loud")
    assert "2/2 frames" in loud and "\r" not in loud
    quiet = run(tmp_path / "quiet", "--quiet")
    assert "frames" not in quiet and "frame/s" not in quiet


def test_a_closed_or_broken_stream_does_not_fail_the_run():
    class Broken(io.StringIO):
        def write(self, text):
            raise BrokenPipeError

    closed = io.StringIO()
    closed.close()
    for stream in (Broken(), closed):
        bar = Progress(2, stream=stream, skipped=1)
        bar.step()
        bar.step()
        assert bar.close().startswith("eval: 2 frames in ")
