"""Issue 16 item 11 (Ray): a local Ray instance started by ``--executor ray`` must not outlive a
driver that is killed alone (SIGKILL: a scheduler's timeout, the out-of-memory killer).

Before the watchdog, Ray's ``raylet`` and ``gcs_server`` exited but ``ray::DashboardAgent`` and
``ray::RuntimeEnvAgent`` were re-parented to init and kept running (and holding stdout) for more
than 10 minutes. One test: Ray is slow to start.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")

_SLEEPER = '''
import os, time
from pathlib import Path


class Sleep:
    """Each actor writes its PID into a folder at setup, then every item sleeps for minutes."""

    def __init__(self, folder):
        self.folder = folder

    def setup(self):
        (Path(self.folder) / str(os.getpid())).write_text("")
        return self.run

    def run(self, item):
        time.sleep(600)
        return item
'''

_DRIVER = ("import sys; from sleeper import Sleep; from vpp4dc.runs.executors.ray_executor import RayExecutor; "
           "print('started', flush=True); [None for _ in RayExecutor(1).map(Sleep(sys.argv[1]), list(range(4)))]")


def _session_alive(sid: int) -> dict[int, bytes]:
    """``{pid: command line}`` of the live (not zombie) processes in session ``sid``."""
    alive = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ")[:80]
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # state ppid pgrp session ...
        if int(fields[3]) == sid and fields[0] not in ("Z", "X"):
            alive[int(entry.name)] = cmd
    return alive


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
def test_sigkilling_the_driver_of_a_local_ray_run_leaves_no_ray_process_running(tmp_path):
    (tmp_path / "sleeper.py").write_text(_SLEEPER)
    pids = tmp_path / "pids"
    pids.mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", _DRIVER, str(pids)], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, start_new_session=True, env=env)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not list(pids.iterdir()):
            time.sleep(0.1)
        assert list(pids.iterdir()), "the Ray actor did not start"
        names = b" ".join(_session_alive(proc.pid).values())
        assert b"raylet" in names and b"ray::" in names  # the instance and its agents are up
        os.kill(proc.pid, signal.SIGKILL)  # the driver alone
        proc.wait(timeout=10)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and _session_alive(proc.pid):
            time.sleep(0.2)
        assert _session_alive(proc.pid) == {}, "Ray processes outlived the killed driver"
        assert proc.stdout is not None and proc.stdout.read() == b"started\n"  # EOF: nobody holds stdout
    finally:
        for pid in _session_alive(proc.pid):  # only what this test started
            os.kill(pid, signal.SIGKILL)
        if proc.stdout is not None:
            proc.stdout.close()
