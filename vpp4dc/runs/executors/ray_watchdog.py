"""A watchdog that ends the processes of a local Ray instance when the process that started it dies.

Ray's ``raylet`` and ``gcs_server`` notice a dead driver and exit, but the agents the raylet
spawns (``ray::DashboardAgent``, ``ray::RuntimeEnvAgent``) are re-parented and kept running,
holding the driver's stdout open, when the driver is killed alone (SIGKILL, SIGTERM, a
scheduler's timeout, the out-of-memory killer). [`RayWatchdog`][vpp4dc.runs.executors.ray_watchdog.RayWatchdog] starts a small child
process (``python -m vpp4dc.runs.executors.ray_watchdog PID``) that every ``interval`` seconds
records the descendants of the driver that look like Ray's (their command line mentions
``ray``) and were not there before Ray started; when its stdin reaches EOF (the driver closed
it after ``ray.shutdown()``, or died) it sends SIGTERM, then SIGKILL after ``grace`` seconds,
to those of them still alive (same PID *and* start time, so a reused PID is never hit).

Linux only (it reads ``/proc``); elsewhere it does nothing. It writes nothing to the driver's
stdout or stderr and lives in the driver's process group (a kill of the whole group ends it too).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

__all__ = ["RayWatchdog", "descendants", "watch"]

_PROC = Path("/proc")


def _stat(pid: int) -> tuple[int, str] | None:
    """``(ppid, start time in clock ticks)`` of a live, non-zombie ``pid``, or None."""
    try:
        text = (_PROC / str(pid) / "stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()  # state ppid pgrp session ... starttime (22nd field)
    if fields[0] in ("Z", "X"):
        return None
    return int(fields[1]), fields[19]


def _cmdline(pid: int) -> bytes:
    try:
        return (_PROC / str(pid) / "cmdline").read_bytes()
    except OSError:
        return b""


def descendants(root: int) -> dict[int, str]:
    """``{pid: start time}`` of the live descendants of ``root`` (Linux ``/proc``; {} elsewhere)."""
    if not _PROC.is_dir():
        return {}
    children: dict[int, list[int]] = {}
    starts: dict[int, str] = {}
    for entry in _PROC.iterdir():
        if entry.name.isdigit():
            st = _stat(int(entry.name))
            if st is not None:
                children.setdefault(st[0], []).append(int(entry.name))
                starts[int(entry.name)] = st[1]
    out: dict[int, str] = {}
    todo = list(children.get(root, []))
    while todo:
        pid = todo.pop()
        if pid not in out and pid in starts:
            out[pid] = starts[pid]
            todo.extend(children.get(pid, []))
    return out


def _alive(tracked: dict[int, str]) -> list[int]:
    return [pid for pid, start in tracked.items() if (st := _stat(pid)) is not None and st[1] == start]


def watch(root: int, *, interval: float = 0.5, grace: float = 3.0) -> None:
    """The watchdog's body: track Ray's descendants of ``root`` until stdin reaches EOF, then end them.

    Prints ``ready`` once the first scan is done (the parent waits for it).
    """
    before = set(descendants(root))
    tracked: dict[int, str] = {}
    done = threading.Event()
    lock = threading.Lock()

    def scan() -> None:
        with lock:
            for pid, start in descendants(root).items():
                if pid not in before and pid != os.getpid() and pid not in tracked and b"ray" in _cmdline(pid):
                    tracked[pid] = start

    def wait_eof() -> None:  # each line the parent writes asks for a scan now; EOF ends the watch
        try:
            while sys.stdin.buffer.readline():
                scan()
        except OSError:
            pass
        done.set()

    scan()
    print("ready", flush=True)
    threading.Thread(target=wait_eof, daemon=True).start()
    while not done.wait(interval):
        scan()
    for sig, pause in ((signal.SIGTERM, grace), (signal.SIGKILL, 0.0)):
        left = _alive(tracked)
        for pid in left:
            try:
                os.kill(pid, sig)
            except OSError:
                pass
        deadline = time.monotonic() + pause
        while left and time.monotonic() < deadline and _alive(tracked):
            time.sleep(0.05)


class RayWatchdog:
    """The watchdog process of the calling process (see the module docstring).

    Created before ``ray.init`` (the watchdog ignores what already existed), [`scan`][vpp4dc.runs.executors.ray_watchdog.RayWatchdog.scan] after
    it, [`close`][vpp4dc.runs.executors.ray_watchdog.RayWatchdog.close] after ``ray.shutdown()``: it ends what Ray left and waits for the watchdog.
    """

    def __init__(self) -> None:
        self.proc: subprocess.Popen[bytes] | None = None
        if not _PROC.is_dir():
            return
        self.proc = subprocess.Popen([sys.executable, "-m", "vpp4dc.runs.executors.ray_watchdog", str(os.getpid())],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     close_fds=True)
        assert self.proc.stdout is not None
        self.proc.stdout.readline()  # "ready": its first scan is done
        self.proc.stdout.close()

    def scan(self) -> None:
        """Ask for a scan now (after ``ray.init``: Ray's daemons are recorded at once)."""
        if self.proc is not None and self.proc.stdin is not None:
            try:
                self.proc.stdin.write(b"scan\n")
                self.proc.stdin.flush()
            except OSError:
                pass

    def close(self, timeout: float = 10.0) -> None:
        """Close the watchdog's stdin: it ends Ray's leftover processes, then exits."""
        if self.proc is None:
            return
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=timeout)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
        self.proc = None


if __name__ == "__main__":  # python -m vpp4dc.runs.executors.ray_watchdog PID
    watch(int(sys.argv[1]))
