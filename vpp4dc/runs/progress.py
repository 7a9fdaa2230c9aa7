"""Progress of a run over frames (``vpp4dc eval``, ``sweep``, ``complete --input-folder``).

On a terminal: a [tqdm](https://tqdm.github.io) progress bar (done/total, frames/s, ETA, the
current frame). Anywhere else (a log file, a pipe, a batch system's output): plain lines, one
on the first frame, then at most one every ``interval`` seconds and one on the last frame,
with no carriage return, so a log reads line by line. A resumed run says first how many
frames it skipped. ``vpp4dc ... --quiet`` (``progress=False`` in the API) prints none of it.
"""

from __future__ import annotations

import sys
import time
from typing import Any

__all__ = ["Progress"]


def _is_terminal(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


class Progress:
    """The progress of ``total`` frames on ``stream`` (default standard error).

    Args:
        total: frames this run computes (None: unknown; no ETA).
        label: what runs, e.g. ``"eval (local)"``; starts every line.
        stream: a text stream; default ``sys.stderr``.
        skipped: frames a resumed run found done and does not compute; said once, first
            (nothing when 0).
        interval: seconds between two plain lines (off a terminal); > 0.
        bar: True for the tqdm bar, False for plain lines; None (default): the bar when
            ``stream`` is a terminal.
    """

    def __init__(self, total: int | None, label: str = "eval", stream: Any = None, *, skipped: int = 0,
                 interval: float = 10.0, bar: bool | None = None) -> None:
        self.total, self.label, self.done, self.skipped = total, label, 0, int(skipped)
        self.stream = stream if stream is not None else sys.stderr
        self.interval = float(interval) if interval > 0 else 10.0
        self.start = time.perf_counter()
        self._last_line: float | None = None
        self._bar: Any = None
        if self.skipped:
            left = f"; {total} to compute" if total is not None else ""
            self._print(f"{label}: resuming: {self.skipped} frame(s) already done, skipped{left}")
        if bar if bar is not None else _is_terminal(self.stream):
            from tqdm import tqdm  # type: ignore[import-untyped]  # (no stubs needed: used as Any)

            self._bar = tqdm(total=total, desc=label, file=self.stream, unit="frame", dynamic_ncols=True,
                             leave=False)

    def _print(self, line: str) -> None:
        try:
            print(line, file=self.stream, flush=True)
        except (BrokenPipeError, ValueError):  # a closed pipe or stream: progress is not worth failing for
            pass

    def _rate(self, now: float | None = None) -> tuple[float, float]:
        elapsed = (time.perf_counter() if now is None else now) - self.start
        return elapsed, (self.done / elapsed if elapsed > 0 else 0.0)

    def line(self, now: float | None = None) -> str:
        """The plain progress line as it stands (at ``now``, a ``time.perf_counter()`` value; default:
        the present): ``"eval (local): 3/10 frames (30%), 1.52 frames/s, ETA 5 s"``."""
        elapsed, rate = self._rate(now)
        if self.total:
            eta = f", ETA {(self.total - self.done) / rate:.0f} s" if rate > 0 else ""
            return (f"{self.label}: {self.done}/{self.total} frames ({100 * self.done / self.total:.0f}%), "
                    f"{rate:.2f} frames/s{eta}")
        return f"{self.label}: {self.done} frames, {rate:.2f} frames/s"

    def step(self, note: str = "") -> None:
        """One more frame done; ``note`` (e.g. the frame's name) is shown beside the count."""
        self.done += 1
        if self._bar is not None:
            if note:
                self._bar.set_postfix_str(note[:60], refresh=False)
            self._bar.update(1)
            return
        now = time.perf_counter()
        last = self.total is not None and self.done >= self.total
        if self._last_line is None or last or now - self._last_line >= self.interval:
            self._last_line = now
            self._print(self.line(now) + (f" [{note}]" if note else ""))

    def close(self, note: str = "") -> str:
        """End the bar; print and return the throughput line (``note`` appended)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elapsed, rate = self._rate()
        line = f"{self.label}: {self.done} frames in {elapsed:.1f} s ({rate:.2f} frames/s){note}"
        if self.skipped:
            line += f"; {self.skipped} skipped (done before)"
        self._print(line)
        return line
