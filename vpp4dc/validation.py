"""Small checks shared by the public functions: each raises [`InputError`][vpp4dc.errors.InputError] naming the argument."""

from __future__ import annotations

import os
import operator
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError


def as_image(image: Any, name: str = "image") -> NDArray[np.float32]:
    """Validate an image and return it as a float32 ``(H, W, C)`` array with values in 0..255.

    Accepts ``(H, W)`` grey, ``(H, W, 1)``, ``(H, W, 3)`` RGB or ``(H, W, 4)`` RGBA (alpha is
    dropped); dtypes uint8 (0..255), uint16 (0..65535, rescaled to 0..255) or float
    (values must lie in 0..255). NaN/inf are rejected. A float image whose values all lie
    in 0..1 (but not all 0) is refused: it is almost surely scaled to 0..1 (as
    ``skimage.img_as_float`` or ``torchvision.ToTensor`` give), and reading it as 0..255
    would paint a nearly black pair; multiply it by 255 (or pass uint8).
    The input array is never modified.
    """
    arr = np.asarray(image)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] not in (1, 3, 4):
        raise InputError(
            f"{name}: expected shape (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got {np.shape(image)}"
        )
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise InputError(f"{name}: image is empty, shape {arr.shape}")
    if arr.shape[2] == 4:
        arr = arr[:, :, :3]
    if arr.dtype == np.uint8:
        out = arr.astype(np.float32)
    elif arr.dtype == np.uint16:
        out = arr.astype(np.float32) * np.float32(255.0 / 65535.0)
    elif arr.dtype.kind == "f":
        out = arr.astype(np.float32)
        lo, hi = out.min(), out.max()  # NaN when any value is NaN; +-inf when any is infinite
        if not (np.isfinite(lo) and np.isfinite(hi)):
            raise InputError(f"{name}: contains NaN or inf values")
        if lo < 0 or hi > 255:
            raise InputError(f"{name}: float images must hold values in 0..255, got {lo:g}..{hi:g}")
        if 0 < hi <= 1.0:
            raise InputError(
                f"{name}: float image with values in {out.min():g}..{out.max():g}, i.e. scaled to 0..1; "
                "vpp4dc reads float images as 0..255: pass image * 255 (or a uint8 image)"
            )
    elif arr.dtype == np.bool_ or arr.dtype.kind in "iu":
        raise InputError(f"{name}: dtype {arr.dtype} is not supported; use uint8, uint16 or float32 0..255")
    else:
        raise InputError(f"{name}: dtype {arr.dtype} is not an image dtype")
    return out


def as_depth_map(depth: Any, name: str = "sparse_depth") -> NDArray[np.float32]:
    """Validate a sparse depth map in metres and return it as float32 ``(H, W)``; 0 means no hint.

    NaN, inf and negative values are rejected with an error that counts them: a depth map
    that holds them was almost always decoded wrongly, so vpp4dc does not guess.
    """
    arr = np.asarray(depth)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2:
        raise InputError(f"{name}: expected a 2-D (H, W) depth map in metres, got shape {np.shape(depth)}")
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise InputError(f"{name}: dtype {arr.dtype} is not numeric")
    if arr.dtype.kind in "iu":
        raise InputError(
            f"{name}: integer dtype {arr.dtype}; depth must be float metres "
            "(read KITTI PNGs with vpp4dc.io.read_depth, which divides by 256)"
        )
    with np.errstate(over="ignore", under="ignore"):
        out = arr.astype(np.float32)
    if out.size and arr.dtype == np.float32 and out.min() >= 0 and out.max() < np.inf:
        return out  # the common case in two reductions (min is NaN when any value is NaN)
    n_nan = int(np.isnan(out).sum())
    if n_nan:
        raise InputError(f"{name}: {n_nan} NaN value(s); use 0 for 'no measurement'")
    n_inf = int(np.isinf(out).sum())
    if n_inf:
        n_big = n_inf - int(np.isinf(arr).sum())
        big = f" ({n_big} of them finite but beyond float32, > 3.4e38 m)" if n_big else ""
        raise InputError(f"{name}: {n_inf} infinite value(s){big}; use 0 for 'no measurement'")
    if arr.dtype != np.float32:
        # positive depths below float32's range must stay hints (the pipeline then drops and
        # counts them as out of range), not silently turn into 0 = "no measurement"
        lost = (out == 0) & (arr > 0)
        if lost.any():
            out[lost] = np.nextafter(np.float32(0), np.float32(1))
    n_neg = int((out < 0).sum())
    if n_neg:
        raise InputError(f"{name}: {n_neg} negative depth value(s) (min {out.min():g} m)")
    return out


def positive_finite(value: Any, name: str) -> float:
    """Return ``value`` as a float, raising [`InputError`][vpp4dc.errors.InputError] unless it is finite and > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number, got {value!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise InputError(f"{name}: must be a finite number > 0, got {value!r}")
    return v


def same_shape(a_shape: tuple[int, ...], b_shape: tuple[int, ...], a: str, b: str) -> None:
    """Raise [`InputError`][vpp4dc.errors.InputError] unless the first two dimensions agree."""
    if tuple(a_shape[:2]) != tuple(b_shape[:2]):
        raise InputError(f"{a} has shape {tuple(a_shape[:2])} but {b} has shape {tuple(b_shape[:2])}; they must match")


def round_up(value: int, divisor: int) -> int:
    """The smallest multiple of ``divisor`` (>= 1) that is >= ``value`` (e.g. a padded size in px)."""
    if divisor < 1:
        raise InputError(f"divisor: an integer >= 1, got {divisor!r}")
    return -(-int(value) // int(divisor)) * int(divisor)


def available_memory() -> int | None:
    """Bytes of memory this machine can still give a process without swapping (Linux
    ``MemAvailable``; elsewhere the free physical pages), or None when unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def process_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one, else ``os.cpu_count``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def thread_limit() -> int:
    """The threads a compiled loop of vpp4dc may use by default: `process_cpus`, capped by
    ``OMP_NUM_THREADS`` when it is set to a positive integer (the executors set it in their
    workers so that N workers on N cores do not oversubscribe them)."""
    cpus = process_cpus()
    env = os.environ.get("OMP_NUM_THREADS", "").strip()
    if env.isdigit() and int(env) >= 1:
        return min(cpus, int(env))
    return cpus


def check_memory(needed: int, what: str, advice: str, *, held: int = 0) -> None:
    """Raise [`InputError`][vpp4dc.errors.InputError] when ``what`` needs more than the available memory (bytes),
    with the estimate and ``advice`` (the option that helps), instead of an allocation failure
    deep in a library or the out-of-memory killer; does nothing when the memory is unknown.
    ``held``: bytes of the estimate the caller already holds and reuses (e.g. a runtime's arena
    after an earlier run), which need not be available again."""
    available = available_memory()
    if available is not None and needed - held > available:
        again = f" ({held / 1e9:.3g} GB of it already held)" if held > 0 else ""
        raise InputError(f"{what} needs about {needed / 1e9:.3g} GB of memory{again}, but {available / 1e9:.3g} GB are "
                         f"available: {advice}")


def fitting_batch(memory_bytes: Callable[[int], int], n: int) -> int:
    """The largest number of items ``k`` in ``1..n`` whose estimate ``memory_bytes(k)`` (bytes)
    fits the available memory, so that a batch runs in chunks instead of failing; ``n`` when
    the memory is unknown, 1 when not even one item fits (then [`check_memory`][vpp4dc.validation.check_memory]
    names the problem)."""
    available = available_memory()
    if available is None or n <= 1 or memory_bytes(n) <= available:
        return max(1, n)
    lo, hi = 1, n  # memory_bytes grows with k: the largest k that fits, by bisection
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if memory_bytes(mid) <= available:
            lo = mid
        else:
            hi = mid - 1
    return lo


def integer_option(name: str, value: Any) -> int:
    """``value`` as an ``int`` (any integer type, not ``bool`` or a float), else [`InputError`][vpp4dc.errors.InputError]
    naming the option ``name``: the check plugins use for integer options."""
    if isinstance(value, bool):
        raise InputError(f"{name}: expected an integer, got {value!r}")
    try:
        return operator.index(value)
    except TypeError:
        raise InputError(f"{name}: expected an integer, got {value!r}") from None
