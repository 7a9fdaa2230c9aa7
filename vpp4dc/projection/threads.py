"""How many threads the projector's compiled loops use.

Every compiled loop of ``vpp4dc.projection._kernels`` that shares its work out (the render's
chunks of rows, the per-tap and per-pixel loops of the patterns and of `painted_taps`) asks
`worker_threads` how many threads to use: as many as the work is worth (one per ``grain``
units), at most the cap. The cap is `vpp4dc.validation.thread_limit` (the CPUs this process may
run on, capped by ``OMP_NUM_THREADS``), or what `thread_cap` sets for a block of code:
[`VirtualPatternProjector.project`][vpp4dc.projection.projector.VirtualPatternProjector.project]
sets its ``threads`` for everything it calls (patterns included). No result depends on it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

from vpp4dc.validation import thread_limit

#: Units of work (e.g. taps or pixels, about a nanosecond each) below which an extra thread
#: costs more than it saves (waking a helper thread and waiting for it is microseconds).
MIN_WORK: int = 1 << 16

_CAP: ContextVar[int | None] = ContextVar("vpp4dc_projection_threads", default=None)


def worker_threads(work: int, grain: int = MIN_WORK, threads: int | None = None) -> int:
    """Threads for ``work`` units: one per ``grain`` units (at least one), at most ``threads``
    (None: the cap of the enclosing `thread_cap`, else `vpp4dc.validation.thread_limit`)."""
    limit = threads if threads is not None else _CAP.get()
    if limit is None:
        limit = thread_limit()
    return max(1, min(int(limit), int(work) // int(grain)))


@contextmanager
def thread_cap(threads: int | None) -> Iterator[None]:
    """Cap `worker_threads` at ``threads`` in this block (None: `vpp4dc.validation.thread_limit`, read once)."""
    token = _CAP.set(thread_limit() if threads is None else int(threads))
    try:
        yield
    finally:
        _CAP.reset(token)
