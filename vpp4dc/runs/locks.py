"""Output folders of long runs: one run at a time per folder, checked before any work starts.

``vpp4dc complete``, ``vpp4dc eval`` and [`vpp4dc.evaluation.runner.evaluate`][vpp4dc.evaluation.runner.evaluate] hold
[`OutputLock`][vpp4dc.runs.locks.OutputLock] on their output folder while they write into it:

* the folder is created and a lock file ``.vpp4dc.lock`` (holding the host name, PID and
  start time of the run) is created in it with ``O_EXCL``: this is also the check that the
  folder is writable, so an unwritable folder fails *before* any frame is computed;
* a second run into the same folder refuses with [`OutputError`][vpp4dc.errors.OutputError]
  naming the PID that holds it, instead of interleaving its files with the first run's;
* ``vpp4dc complete --image`` locks only its own outputs (``.<image stem>.vpp4dc.lock``, see
  [`image_lock_name`][vpp4dc.runs.locks.image_lock_name]), so parallel runs on different images may share a folder. One
  discipline covers both kinds: the folder lock is exclusive, image locks are shared with each
  other, and each side first creates its own lock file and then looks for the other kind's
  (a live folder lock for an image lock, any live image lock for a folder lock), giving its
  own up when it finds one. Of two runs starting together at least one sees the other
  (each file exists before its owner looks), so a single-image run never writes into a
  folder that ``complete --input-folder`` or ``eval`` is writing, nor the other way round.
  So that runs starting together are not all refused, an image run that finds a folder lock
  less than two seconds old waits up to a second for it to go (the folder run gives up when
  it sees the image lock; a folder lock that stays has not seen it, and the image run gives up);
* a lock left by a run that was killed (its PID no longer exists on this host) is taken
  over, so a rerun resumes; a lock from another host (shared file system) is never
  guessed stale: the message says which file to delete once that run is gone;
* the lock file is removed when the run ends, normally or by an exception.

[`check_output_outside_inputs`][vpp4dc.runs.locks.check_output_outside_inputs] refuses an output folder that is, or lies inside, an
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

__all__ = ["IMAGE_LOCK_SUFFIX", "LOCK_NAME", "OutputLock", "check_output_outside_inputs", "image_lock_name"]

#: Name of the lock file a run keeps in its output folder.
LOCK_NAME = ".vpp4dc.lock"

#: Every image lock's name ends so (``.<stem>.vpp4dc.lock``): the folder lock finds them by it.
IMAGE_LOCK_SUFFIX = ".vpp4dc.lock"


def image_lock_name(stem: str) -> str:
    """The name of the lock of one image's outputs in an output folder: ``.<stem>.vpp4dc.lock``
    (a ``/`` or ``\\`` in ``stem`` becomes ``_``)."""
    return "." + stem.replace("/", "_").replace("\\", "_") + IMAGE_LOCK_SUFFIX


def _is_image_lock(name: str) -> bool:
    return name != LOCK_NAME and name.startswith(".") and name.endswith(IMAGE_LOCK_SUFFIX)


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


def _describe(path: Path) -> tuple[dict[str, object] | None, str]:
    """``(record, words)`` of the run holding the lock file ``path``."""
    try:
        holder = json.loads(path.read_text())
        if not isinstance(holder, dict):
            raise ValueError("not an object")
    except (OSError, ValueError):
        return None, "an unreadable lock"
    text = f"{holder.get('what', 'a run')} (pid {holder.get('pid')} on {holder.get('host')}, since {holder.get('started')})"
    return holder, text


def _is_stale(path: Path) -> bool:
    """True when the lock file ``path`` is gone or was left by a run that no longer exists
    (same host, dead PID; unreadable and older than a minute). Another host's lock is never stale."""
    holder, _ = _describe(path)
    if holder is None:  # unreadable: a run may be writing it right now; only an old one is stale
        try:
            return time.time() - path.stat().st_mtime >= 60
        except FileNotFoundError:
            return True
    if holder.get("host") != socket.gethostname():
        return False
    value = holder.get("pid")
    try:
        pid = int(value) if isinstance(value, (int, str)) else -1
    except ValueError:
        pid = -1
    return pid != os.getpid() and not _pid_alive(pid)


#: An image lock that finds a folder lock this young (s) waits up to `DECIDE_S` for it to go.
YOUNG_S = 2.0
DECIDE_S = 1.0


def _wait_for_a_new_folder_lock_to_decide(path: Path) -> None:
    """Return when the folder lock ``path`` is gone, or older than `YOUNG_S`, or after `DECIDE_S`.

    The tie-break of runs that start together: a folder lock that was just created may be
    about to see this image lock and give itself up (a folder run never waits), so the image
    run waits a moment for that instead of giving up too, which would leave every run refused.
    A folder lock that stays has not seen this image lock: the image run then gives up.
    """
    deadline = time.monotonic() + DECIDE_S
    while time.monotonic() < deadline:
        try:
            age = time.time() - path.stat().st_mtime
        except FileNotFoundError:
            return
        if age >= YOUNG_S:
            return
        time.sleep(0.01)


class OutputLock:
    """Use of an output folder by one run (a context manager): the whole folder, or one image's outputs.

    Args:
        folder: the output folder; created (with its parents) when missing.
        what: the command or function holding it, for messages (e.g. ``"vpp4dc eval"``).
        name: the lock file's name in ``folder``: `LOCK_NAME` (the default) locks the
            whole folder, exclusively (no image lock may be live in it); a name of
            [`image_lock_name`][vpp4dc.runs.locks.image_lock_name] locks one image's outputs, so runs on different images can
            share a folder while two runs on the same image cannot, and none runs while the
            folder is locked.

    Raises (on ``acquire`` / ``__enter__``):
        OutputError: the folder cannot be created or written, or another live run holds it
            (or, for an image lock, the folder; for the folder lock, an image in it).
    """

    def __init__(self, folder: str | os.PathLike[str], *, what: str = "vpp4dc", name: str = LOCK_NAME) -> None:
        if not name or "/" in name or "\\" in name or name in (".", ".."):
            raise ValueError(f"name: a plain file name is needed for the lock, got {name!r}")
        if name != LOCK_NAME and not _is_image_lock(name):
            raise ValueError(f"name: {LOCK_NAME!r} or an image lock '.<stem>{IMAGE_LOCK_SUFFIX}' "
                             f"(image_lock_name), got {name!r}")
        self.folder = Path(os.fspath(folder))
        self.path = self.folder / name
        self.what = what
        self.exclusive = name == LOCK_NAME
        self._held = False

    def acquire(self) -> OutputLock:
        """Create the folder and the lock file, or raise [`OutputError`][vpp4dc.errors.OutputError]."""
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
                _, text = _describe(self.path)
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
            self._check_the_other_kind()
            return self
        raise OutputError(f"{self.path}: could not take the lock (it keeps reappearing)")  # pragma: no cover

    def _check_the_other_kind(self) -> None:
        """With this lock file in place: give it up and raise when a live lock of the other
        kind is in the folder (an image lock for the folder lock, the folder lock for an image lock)."""
        if self.exclusive:
            try:
                names = sorted(n for n in os.listdir(self.folder) if _is_image_lock(n))
            except OSError:
                names = []
            others = [self.folder / n for n in names]
        else:
            others = [self.folder / LOCK_NAME]
        for other in others:
            if not self.exclusive and not _is_stale(other):
                _wait_for_a_new_folder_lock_to_decide(other)
            if not os.path.lexists(other) or _is_stale(other):
                continue  # a killed run's lock is ignored here (its own kind takes it over)
            _, text = _describe(other)
            self.release()
            whose = "one image's outputs in this output folder" if self.exclusive else "this output folder"
            raise OutputError(
                f"{self.folder}: another run is writing into {whose}: {text}. Wait for it, choose another "
                f"output folder, or delete {other} if no such run is alive"
            )

    def _take_over_stale(self) -> bool:
        """Remove a lock whose run is gone (same host, dead PID); True when removed."""
        if not _is_stale(self.path):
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
    """Raise [`InputError`][vpp4dc.errors.InputError] when ``out`` is one of the input folders or lies inside one.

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
