"""Issue 16 item 12: ``vpp4dc export`` at 32000 x 32000 was killed by the out-of-memory killer at
24 GB; the memory a trace needs is now estimated before it starts and a size that does not fit is
refused with the estimate and the option that helps."""

from __future__ import annotations

import time

import pytest

pytest.importorskip("torch")

import vpp4dc.validation  # noqa: E402
from vpp4dc.cli import main  # noqa: E402
from vpp4dc.errors import InputError  # noqa: E402
from vpp4dc_torch.export import EXPORT_BYTES_PER_PIXEL, export_memory_bytes, export_onnx  # noqa: E402


def test_exporting_at_32000_square_is_refused_with_the_estimate_before_tracing(tmp_path):
    out = tmp_path / "big.onnx"
    t0 = time.perf_counter()
    with pytest.raises(InputError, match=r"export: tracing raft-stereo at 32000x32000 needs about 2\.05e\+03 GB "
                                         r"of memory, .* available: trace at a smaller --height/--width"):
        export_onnx("raft-stereo", weights="vpp-synth", height=32000, width=32000, output=out, dynamic=True)
    assert time.perf_counter() - t0 < 60  # refused at once, not after minutes of tracing
    assert not out.exists() and not out.with_suffix(".json").exists()


def test_export_cli_refuses_a_size_that_does_not_fit_and_writes_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(vpp4dc.validation, "available_memory", lambda: 200_000_000)
    out = tmp_path / "m.onnx"
    code = main(["export", "raft-stereo", "--weights", "vpp-synth", "--height", "64", "--width", "96",
                 "-o", str(out)])
    assert code != 0
    err = capsys.readouterr().err
    assert "needs about 0.312 GB of memory, but 0.2 GB are available" in err and "Traceback" not in err
    assert not out.exists() and not out.with_suffix(".json").exists()


def test_the_export_memory_estimate_bounds_the_measured_peaks():
    # peak RSS growth measured for raft-stereo vpp-synth (docs/onnx.md): 155, 246, 625 MB
    for (h, w), measured in (((64, 96), 155e6), ((256, 320), 246e6), ((512, 640), 625e6)):
        assert measured <= export_memory_bytes(h, w) <= 2.5 * measured
    assert export_memory_bytes(1000, 1000) - export_memory_bytes(0, 0) == EXPORT_BYTES_PER_PIXEL * 10**6
