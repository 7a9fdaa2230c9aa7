"""Output folders of long runs: one run at a time per folder, checked before any work starts.

``vpp4dc complete``, ``vpp4dc eval`` and :func:`vpp4dc.evaluation.runner.evaluate` hold
:class:`OutputLock` on their output folder while they write into it:

* the folder is created and a lock file ``.vpp4dc.lock`` (holding the host name, PID and
  start time of the run) is created in it with ``O_EXCL``: this is also the check that the
  folder is writable, so an unwritable folder fails *before* any frame is computed;
* a second run into the same folder refuses with :class:`~vpp4dc.errors.OutputError`
  naming the PID that holds it, instead of interleaving its files with the first run's
  (``vpp4dc complete`` locks only its own outputs, ``.<image stem>.vpp4dc.lock``, so
  parallel runs on different images may share a folder);
* a lock left by a run that was killed (its PID no longer exists on this host) is taken
  over, so a rerun resumes; a lock from another host (shared file system) is never
  guessed stale: the message says which file to delete once that run is gone;
* the lock file is removed when the run ends, normally or by an exception.

:func:`check_output_outside_inputs` refuses an output folder that is, or lies inside, an
input folder (a run never writes into the data it reads).
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType

from vpp4dc.errors import InputError, OutputError

__all__ = ["LOCK_NAME", "OutputLock", "check_output_outside_inputs"]

#: Name of the lock file a run keeps in its output folder.
LOCK_NAME = ".vpp4dc.lock"


def _pid_alive(pid: int) -> bool:
    """True when a process with this PID exists on this host (or cannot be probed)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    except OSError:  # pragma: no cover - platforms without signal 0: assume alive
        return True
    return True


class OutputLock:
    """Exclusive use of an output folder by one run (a context manager).

    Args:
        folder: the output folder; created (with its parents) when missing.
        what: the command or function holding it, for messages (e.g. ``"vpp4dc eval"``).
        name: the lock file's name in ``folder``: :data:`LOCK_NAME` locks the whole folder;
            ``vpp4dc complete`` uses one name per output stem, so runs on different images
            can share a folder while two runs on the same image cannot.

    Raises (on ``acquire`` / ``__enter__``):
        OutputError: the folder cannot be created or written, or another live run holds it.
    """

    def __init__(self, folder: str | os.PathLike[str], *, what: str = "vpp4dc", name: str = LOCK_NAME) -> None:
        if not name or "/" in name or "\\" in name or name in (".", ".."):
            raise ValueError(f"name: a plain file name is needed for the lock, got {name!r}")
        self.folder = Path(os.fspath(folder))
        self.path = self.folder / name
        self.what = what
        self._held = False

    def _describe_holder(self) -> tuple[dict[str, object] | None, str]:
        try:
            holder = json.loads(self.path.read_text())
            if not isinstance(holder, dict):
                raise ValueError("not an object")
        except (OSError, ValueError):
            return None, "an unreadable lock"
        text = f"{holder.get('what', 'a run')} (pid {holder.get('pid')} on {holder.get('host')}, since {holder.get('started')})"
        return holder, text

    def acquire(self) -> OutputLock:
        """Create the folder and the lock file, or raise :class:`OutputError`."""
        if self.folder.exists() and not self.folder.is_dir():
            raise OutputError(f"{self.folder}: output folder is a file, not a folder")
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{self.folder}: cannot create the output folder ({exc.strerror or exc})") from None
        record = {
            "what": self.what,
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        data = json.dumps(record).encode()
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                if self._take_over_stale():
                    continue
                _, text = self._describe_holder()
                raise OutputError(
                    f"{self.folder}: another run is writing into this output folder: {text}. Wait for it, "
                    f"choose another output folder, or delete {self.path} if no such run is alive"
                ) from None
            except OSError as exc:
                raise OutputError(
                    f"{self.folder}: output folder is not writable ({exc.strerror or exc}); nothing was computed"
                ) from None
            try:
                with os.fdopen(fd, "wb") as fh:
                    fh.write(data)
            except OSError as exc:
                self.path.unlink(missing_ok=True)
                raise OutputError(f"{self.path}: cannot write the lock file ({exc.strerror or exc})") from None
            self._held = True
            return self
        raise OutputError(f"{self.path}: could not take the lock (it keeps reappearing)")  # pragma: no cover

    def _take_over_stale(self) -> bool:
        """Remove a lock whose run is gone (same host, dead PID); True when removed."""
        holder, _ = self._describe_holder()
        if holder is None:
            # unreadable: a run may be writing it right now; only an old one is stale
            try:
                age = time.time() - self.path.stat().st_mtime
            except FileNotFoundError:
                return True
            if age < 60:
                return False
        elif holder.get("host") != socket.gethostname():
            return False
        else:
            value = holder.get("pid")
            try:
                pid = int(value) if isinstance(value, (int, str)) else -1
            except ValueError:
                pid = -1
            if pid == os.getpid() or _pid_alive(pid):
                return False
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise OutputError(f"{self.path}: stale lock cannot be removed ({exc.strerror or exc})") from None
        return True

    def release(self) -> None:
        """Remove the lock file (idempotent)."""
        if self._held:
            self._held = False
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.release()


def check_output_outside_inputs(out: str | os.PathLike[str], inputs: Iterable[str | os.PathLike[str]]) -> None:
    """Raise :class:`InputError` when ``out`` is one of the input folders or lies inside one.

    Args:
        out: the output folder (need not exist yet).
        inputs: input folders (or files: their folder is not checked, only the file itself).
    """
    o = Path(os.fspath(out)).resolve()
    for item in inputs:
        p = Path(os.fspath(item)).resolve()
        if o == p or (p.is_dir() and p in o.parents):
            raise InputError(
                f"output folder {Path(os.fspath(out))} is inside the input {Path(os.fspath(item))}: a run never writes "
                "into its inputs; choose an output folder outside it"
            )
