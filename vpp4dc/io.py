"""Reading and writing depth maps and images.

Depth maps in memory are always float32 ``(H, W)`` arrays in **metres**, with ``0`` meaning
"no measurement". On disk they can be stored as (``format=``, extension picked when
``format=None``):

* ``"kitti"`` (``.png``): uint16 single-channel PNG, metres = value / 256.
* ``"mm"`` (declare it; ``.png`` means kitti): uint16 single-channel PNG, metres = value / 1000
  (NYU style).
* ``"npy"`` (``.npy``): float array in metres.
* ``"npz"`` (``.npz``): float array under key ``depth`` (or the archive's only array).
* ``"pfm"`` (``.pfm``): grey ``Pf`` Portable Float Map in metres.

Reading float formats (npy, npz, pfm) turns NaN, inf and negative values into ``0`` (no
measurement); writing does the same for every format. Images are uint8 ``(H, W, 3)`` RGB.

Errors: [`MissingFileError`][vpp4dc.errors.MissingFileError] when a path does not exist,
[`DataFileError`][vpp4dc.errors.DataFileError] when a file is empty, truncated, undecodable, of an
unknown extension or of the wrong bit depth / layout (the message names the path), and
[`InputError`][vpp4dc.errors.InputError] for bad arrays or arguments handed to the writers, and
[`OutputError`][vpp4dc.errors.OutputError] (a ``DataFileError``) when a file cannot be written
(folder not writable, disk full: the temporary file is removed, the target is untouched).
No function here modifies the caller's arrays. Writers are atomic: they write a temporary
file in the target's directory and ``os.replace`` it onto the target, so a reader never sees
a half-written file, and they create missing parent directories. [`write_files_atomically`][vpp4dc.io.write_files_atomically]
does the same for a set of files (one frame's outputs): all are replaced, or none.
"""

from __future__ import annotations

import io as _pyio
import os
import re
import secrets
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, overload

import cv2
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import DataFileError, InputError, MissingFileError, OutputError

if TYPE_CHECKING:  # the geometry is a later stage than the shared ground: imported where used
    from vpp4dc.geometry.camera import Intrinsics

__all__ = [
    "DEPTH_FORMATS",
    "read_depth",
    "read_image",
    "read_intrinsics",
    "read_matrix",
    "read_pfm",
    "write_depth",
    "write_image",
    "write_intrinsics",
    "write_pfm",
]

#: Depth formats understood by :func:`read_depth` and :func:`write_depth`.
DEPTH_FORMATS: tuple[str, ...] = ("kitti", "mm", "npy", "npz", "pfm")

_EXTENSION_FORMATS = {".png": "kitti", ".npy": "npy", ".npz": "npz", ".pfm": "pfm"}
_PNG_SCALES = {"kitti": 256.0, "mm": 1000.0}
_PNG_UNITS = {"kitti": "1/256 m", "mm": "mm"}
_IMAGE_EXTENSIONS = {".png": ".png", ".jpg": ".jpg", ".jpeg": ".jpg"}


# --------------------------------------------------------------------------- helpers


def _read_bytes(path: str | os.PathLike[str]) -> tuple[Path, bytes]:
    """Return the path and the whole content of the file, raising vpp4dc errors."""
    p = Path(os.fspath(path))
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise MissingFileError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise DataFileError(f"{p}: is a directory, expected a file") from None
    except OSError as exc:
        raise DataFileError(f"{p}: cannot be read ({exc.strerror or exc})") from None
    if not data:
        raise DataFileError(f"{p}: file is empty (0 bytes)")
    return p, data


def _atomic_write(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same directory + os.replace."""
    return write_files_atomically([(path, data)])[0]


#: Suffix of the temporaries of :func:`write_files_atomically` (``.<name>.<12 hex>.tmp``, and
#: ``.<name>.<12 hex>.old.tmp`` for a replaced file moved aside); a run cleans them up.
TEMP_SUFFIX = ".tmp"


def _temporary(p: Path, kind: str = "") -> tuple[Path, int]:
    """A new temporary file beside ``p`` (created with ``O_EXCL``) and its descriptor."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = p.with_name(f".{p.name}.{secrets.token_hex(6)}{kind}{TEMP_SUFFIX}")
        try:
            # Mode 0o666 filtered by the umask: the final file gets ordinary permissions.
            return tmp, os.open(tmp, flags, 0o666)
        except FileExistsError:
            continue
        except OSError as exc:
            raise OutputError(f"{p}: cannot create a file there ({exc.strerror or exc})") from None
    raise OutputError(f"{p}: could not create a temporary file next to it")  # pragma: no cover


def leftover_temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """The temporaries that an interrupted [`write_files_atomically`][vpp4dc.io.write_files_atomically] (a killed process)
    left beside ``path`` (its own names only, never another file's), sorted."""
    p = Path(os.fspath(path))
    pattern = re.compile(rf"\.{re.escape(p.name)}\.[0-9a-f]{{12}}(\.old)?{re.escape(TEMP_SUFFIX)}")
    try:
        names = os.listdir(p.parent)
    except OSError:
        return []
    return sorted(p.parent / n for n in names if pattern.fullmatch(n))


def _prepare(p: Path) -> None:
    if p.is_dir():
        raise OutputError(f"{p}: is a directory, cannot write a file there")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{p}: cannot create parent directory ({exc.strerror or exc})") from None


def write_files_atomically(files: Sequence[tuple[str | os.PathLike[str], bytes]]) -> list[Path]:
    """Write several files as one set: all of them, or (on a failure) none.

    1. every ``data`` goes to a temporary ``.<name>.<12 hex>.tmp`` beside its target and is
       flushed to disk (a full disk fails here, before any target is touched);
    2. with more than one file, the targets that exist are moved aside (``.<name>.<hex>.old.tmp``),
       the **last** one first;
    3. the temporaries are renamed onto their targets in the given order, the **last** one
       last, and the moved-aside files are deleted.

    So while the last target exists the set on disk is whole (all old or all new): a process
    killed between two renames leaves the last target missing and its temporary beside it
    ([`leftover_temporaries`][vpp4dc.io.leftover_temporaries]), never a mix that looks complete. An error in 1-3 removes
    the temporaries and puts the old files back.

    Returns:
        The target paths, in order.

    Raises:
        InputError: the same target twice.
        OutputError: a target is a directory, or a file cannot be created or written (the
            message names it; the old files are untouched).
    """
    targets = [Path(os.fspath(p)) for p, _ in files]
    if len({t.resolve() for t in targets}) != len(targets):
        raise InputError(f"write_files_atomically: the same target twice in {[str(t) for t in targets]}")
    temps: list[Path] = []
    moved: list[tuple[Path, Path]] = []  # (moved-aside file, its target)
    placed: list[Path] = []
    current = targets[0] if targets else Path()
    try:
        for (_, data), target in zip(files, targets):
            current = target
            _prepare(target)
            tmp, fd = _temporary(target)
            temps.append(tmp)
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        if len(targets) > 1:
            for target in reversed(targets):
                current = target
                if os.path.lexists(target):
                    aside, fd = _temporary(target, ".old")
                    os.close(fd)
                    os.replace(target, aside)
                    moved.append((aside, target))
        for tmp, target in zip(temps, targets):
            current = target
            os.replace(tmp, target)
            placed.append(target)
    except BaseException as exc:
        _undo(temps, placed, moved)
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise OutputError(f"{current}: cannot be written ({exc.strerror or exc})") from None
        raise
    for aside, _ in moved:
        try:
            os.unlink(aside)
        except OSError:
            pass
    return targets


def _undo(temps: list[Path], placed: list[Path], moved: list[tuple[Path, Path]]) -> None:
    """Best effort after a failed [`write_files_atomically`][vpp4dc.io.write_files_atomically]: old files back, temporaries gone."""
    for target in placed:
        try:
            os.unlink(target)
        except OSError:
            pass
    for aside, target in reversed(moved):  # moved last-first: restored in reverse, the last target last
        try:
            os.replace(aside, target)
        except OSError:
            pass
    for tmp in temps:
        try:
            os.unlink(tmp)
        except OSError:
            pass


def _decode_image(p: Path, data: bytes) -> NDArray[Any]:
    """Decode image bytes with OpenCV ``IMREAD_UNCHANGED`` (as stored, no EXIF rotation)."""
    try:
        img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # pragma: no cover - depends on the OpenCV build
        raise DataFileError(f"{p}: cannot be decoded as an image ({exc})") from None
    if img is None or img.size == 0:
        raise DataFileError(
            f"{p}: cannot be decoded as an image ({len(data)} bytes; truncated, corrupt "
            "or not an image format OpenCV reads)"
        )
    return img


def _channels(arr: NDArray[Any]) -> int:
    return 1 if arr.ndim == 2 else int(arr.shape[2])


def _resolve_format(path: Path, format: str | None, *, writing: bool) -> str:
    if format is not None:
        if not isinstance(format, str) or format.lower() not in DEPTH_FORMATS:
            raise InputError(
                f"format: unknown depth format {format!r}; expected one of {DEPTH_FORMATS}"
            )
        return format.lower()
    ext = path.suffix.lower()
    if ext not in _EXTENSION_FORMATS:
        action = "write" if writing else "read"
        raise DataFileError(
            f"{path}: cannot tell the depth format from the extension {ext or '(none)'!r}; "
            f"known extensions are {tuple(_EXTENSION_FORMATS)} (.png = kitti), or pass "
            f"format= one of {DEPTH_FORMATS} to {action} it"
        )
    return _EXTENSION_FORMATS[ext]


def _as_numeric_array(array: Any, name: str) -> NDArray[Any]:
    arr = np.asarray(array)
    if arr.dtype == np.bool_ or arr.dtype.kind not in "fiu":
        raise InputError(f"{name}: dtype {arr.dtype} is not a real numeric dtype")
    if arr.size == 0:
        raise InputError(f"{name}: array is empty, shape {arr.shape}")
    return arr


def _as_depth_array(depth: Any, name: str = "depth") -> NDArray[np.float64]:
    """Validate a depth map for writing: float64 ``(H, W)`` copy, NaN/inf/negative -> 0."""
    arr = _as_numeric_array(depth, name)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2:
        raise InputError(
            f"{name}: expected a 2-D (H, W) depth map in metres, got shape {arr.shape}"
        )
    out = arr.astype(np.float64)  # always a copy: the caller's array is untouched
    out[~np.isfinite(out) | (out < 0)] = 0.0
    return out


def _clean_depth(arr: NDArray[Any], p: Path, what: str, invalid: str = "zero") -> NDArray[np.float32]:
    """Turn an array loaded from ``p`` into a float32 (H, W) depth map: NaN/inf/negative -> 0
    (``invalid="zero"``) or a [`DataFileError`][vpp4dc.errors.DataFileError] counting them (``invalid="error"``)."""
    if arr.dtype == np.bool_ or arr.dtype.kind != "f":
        raise DataFileError(
            f"{p}: {what} holds dtype {arr.dtype}; depth files must hold float metres "
            "(integer-coded depth belongs in a 16-bit PNG read with format='kitti' or 'mm')"
        )
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2:
        raise DataFileError(f"{p}: {what} has shape {arr.shape}, expected a 2-D (H, W) depth map")
    if arr.size == 0:
        raise DataFileError(f"{p}: {what} is empty, shape {arr.shape}")
    with np.errstate(over="ignore", invalid="ignore"):
        out = np.array(arr, dtype=np.float32)  # copy, native byte order
        bad = ~np.isfinite(out) | (out < 0)
    if invalid == "error" and bad.any():
        n_nan, n_inf = int(np.isnan(out).sum()), int(np.isinf(out).sum())
        raise DataFileError(
            f"{p}: {what} holds {int(bad.sum())} invalid depth value(s) ({n_nan} NaN, {n_inf} inf or beyond "
            f"float32, {int(bad.sum()) - n_nan - n_inf} negative); a sparse depth uses 0 for 'no measurement' "
            "(read_depth(..., invalid='zero') turns them into 0 explicitly)"
        )
    out[bad] = 0.0
    return out


def read_matrix(path: str | os.PathLike[str], what: str = "matrix") -> NDArray[np.float64]:
    """A 2-D float64 matrix from a text file (numbers separated by whitespace or commas, one row
    per line), e.g. a 3x3 K or a 4x4 extrinsics file.

    Args:
        path: the text file.
        what: what the file is, for the messages (e.g. ``"--extrinsics"``).

    Raises:
        MissingFileError: ``path`` does not exist.
        DataFileError: a directory, an empty file, words instead of numbers, ragged rows,
            NaN or inf.
    """
    p, data = _read_bytes(path)
    if p.suffix.lower() in (".npy", ".npz"):
        raise DataFileError(f"{what} {p}: expected a text file of numbers, got a {p.suffix} file")
    return _matrix_from_text(p, data.decode("utf-8", errors="replace"), what)


def _matrix_from_text(p: Path, text: str, what: str) -> NDArray[np.float64]:
    """[`read_matrix`][vpp4dc.io.read_matrix]'s parsing of the text of file ``p``."""
    text = text.replace(",", " ")
    try:
        values = np.loadtxt(_pyio.StringIO(text), dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise DataFileError(f"{what} {p}: could not read a matrix of numbers ({exc})") from None
    if values.size == 0:
        raise DataFileError(f"{what} {p}: holds no numbers")
    if not np.isfinite(values).all():
        raise DataFileError(f"{what} {p}: holds NaN or inf values")
    return values


_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf|infinity)", re.IGNORECASE)


def read_intrinsics(path: str | os.PathLike[str], what: str = "intrinsics") -> Intrinsics:
    """Pinhole intrinsics from a text file, in any of the layouts docs/formats.md lists.

    Accepted: the 3x3 camera matrix ``K`` (three lines, or KITTI DC's one line of 9 numbers
    ``fx 0 cx 0 fy cy 0 0 1``, row-major), 4 numbers ``fx fy cx cy``, numbers separated by
    whitespace or commas (``[`` ``]`` ``;`` are ignored, so ``[[fx, 0, cx], ...]`` reads too),
    or a VOID-style ``calibration.json`` (``camera`` with ``f_x, f_y, c_x, c_y``; distortion is
    ignored). Values are pixels. [`write_intrinsics`][vpp4dc.io.write_intrinsics] writes the first two layouts.

    Args:
        path: the text file.
        what: what the file is, for the messages (e.g. ``"--intrinsics"``).

    Returns:
        [`Intrinsics`][vpp4dc.geometry.camera.Intrinsics] (``fx``, ``fy``, ``cx``, ``cy`` in px).

    Raises:
        MissingFileError: ``path`` does not exist.
        DataFileError: a directory, binary junk, words instead of numbers, a count other than
            9 or 4, or values no camera has (skew, ``K[2,2] != 1``, a focal length <= 0, NaN).

    ```pycon
    >>> import pathlib, tempfile
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "intrinsics.txt"
    >>> _ = path.write_text("721.5 0 609.6 0 721.5 172.9 0 0 1")   # KITTI DC's one line
    >>> read_intrinsics(path)
    Intrinsics(fx=721.5, fy=721.5, cx=609.6, cy=172.9)

    ```
    """
    from vpp4dc.geometry.camera import Intrinsics

    p, data = _read_bytes(path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise DataFileError(f"{what} {p}: cannot be read as text (binary data)") from None
    try:
        if text.lstrip().startswith("{"):
            return _intrinsics_from_json(p, text, what)
        tokens = re.sub(r"[\[\];]", " ", text).replace(",", " ").split()
        bad = next((t for t in tokens if not _NUMBER.fullmatch(t)), None)
        if bad is not None:
            raise DataFileError(f"{what} {p}: intrinsics must be numbers, found {bad!r} "
                                "(could not read a matrix of numbers)")
        values = _matrix_from_text(p, " ".join(tokens), what).ravel()
        if values.size == 9:
            return Intrinsics.from_matrix(values)
        if values.size == 4:
            return Intrinsics(*values)
    except InputError as exc:
        raise DataFileError(f"{what} {p}: bad intrinsics ({exc})") from None
    raise DataFileError(f"{what} {p}: expected a 3x3 camera matrix (9 numbers) or fx fy cx cy (4 numbers), "
                        f"found {values.size} number(s)")


def _intrinsics_from_json(p: Path, text: str, what: str) -> Intrinsics:
    """The ``camera`` block (``f_x, f_y, c_x, c_y``) of a VOID-style calibration.json."""
    import json

    from vpp4dc.geometry.camera import Intrinsics

    try:
        cam = json.loads(text)["camera"]
        return Intrinsics(fx=cam["f_x"], fy=cam["f_y"], cx=cam["c_x"], cy=cam["c_y"])
    except (ValueError, KeyError, TypeError) as exc:  # InputError is a ValueError: named here too
        raise DataFileError(f"{what} {p}: JSON intrinsics need camera.f_x, f_y, c_x, c_y ({exc!r})") from None


def write_intrinsics(path: str | os.PathLike[str], intrinsics: Intrinsics, *, one_line: bool = False) -> Path:
    """Write ``intrinsics`` as the text [`read_intrinsics`][vpp4dc.io.read_intrinsics] reads back exactly.

    Args:
        path: the text file (written atomically; parent folders are created).
        intrinsics: an [`Intrinsics`][vpp4dc.geometry.camera.Intrinsics] (px).
        one_line: the 9 numbers of ``K`` on one line, row-major (KITTI DC's ``intrinsics.txt``);
            default: three lines of 3.

    Returns:
        The path written.

    Raises:
        InputError: ``intrinsics`` is not an ``Intrinsics``.
        OutputError: the file cannot be written.
    """
    from vpp4dc.geometry.camera import Intrinsics

    if not isinstance(intrinsics, Intrinsics):
        raise InputError(f"intrinsics: expected an Intrinsics(fx, fy, cx, cy), got {type(intrinsics).__name__}")
    rows = [" ".join(repr(float(v)) for v in row) for row in intrinsics.matrix]
    return write_text(path, (" ".join(rows) if one_line else "\n".join(rows)) + "\n")


# --------------------------------------------------------------------------- images


@overload
def read_image(
    path: str | os.PathLike[str], *, allow_16bit: Literal[False] = False
) -> NDArray[np.uint8]: ...


@overload
def read_image(
    path: str | os.PathLike[str], *, allow_16bit: bool
) -> NDArray[np.uint8] | NDArray[np.uint16]: ...


def read_image(
    path: str | os.PathLike[str], *, allow_16bit: bool = False
) -> NDArray[np.uint8] | NDArray[np.uint16]:
    """Read an image file as RGB.

    Args:
        path: any format OpenCV decodes (PNG, JPEG, BMP, TIFF, ...). Pixels are returned as
            stored: EXIF orientation is *not* applied, so they stay aligned with depth maps.
        allow_16bit: accept 16-bit images and return them as uint16 instead of raising.

    Returns:
        ``(H, W, 3)`` RGB array, uint8 (0..255), or uint16 (0..65535) for a 16-bit file when
        ``allow_16bit`` is True. Grey images are repeated into 3 channels; alpha is dropped.

    Raises:
        MissingFileError: ``path`` does not exist.
        DataFileError: the file is empty, undecodable, 16-bit (without ``allow_16bit``) or of
            another bit depth.
    """
    p, data = _read_bytes(path)
    img = _decode_image(p, data)
    if img.dtype == np.uint16:
        if not allow_16bit:
            raise DataFileError(
                f"{p}: is a 16-bit image ({_channels(img)} channel(s)); read_image returns 8-bit "
                "RGB. Pass allow_16bit=True to get uint16, or use read_depth for a depth PNG"
            )
    elif img.dtype != np.uint8:
        raise DataFileError(
            f"{p}: unsupported image dtype {img.dtype} ({_channels(img)} channel(s)); "
            "expected an 8-bit (or, with allow_16bit=True, 16-bit) image"
        )
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 2:
        rgb = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 2:  # grey + alpha
        rgb = np.repeat(img[:, :, :1], 3, axis=2)
    elif img.shape[2] in (3, 4):
        rgb = img[:, :, 2::-1]  # BGR(A) -> RGB, alpha dropped
    else:
        raise DataFileError(f"{p}: image has {img.shape[2]} channels, expected 1, 2, 3 or 4")
    return np.ascontiguousarray(rgb)


def write_image(path: str | os.PathLike[str], rgb: NDArray[Any], *, jpeg_quality: int = 95) -> Path:
    """Write an RGB uint8 image atomically as PNG or JPEG (chosen by the extension).

    The bytes are those of [`image_file_bytes`][vpp4dc.io.image_file_bytes] (same arguments, same errors).

    Args:
        path: target file, ending in ``.png``, ``.jpg`` or ``.jpeg``.
        rgb: ``(H, W, 3)`` RGB or ``(H, W)`` / ``(H, W, 1)`` grey, uint8.
        jpeg_quality: 0..100, used for JPEG only.

    Returns:
        The path written.

    Raises:
        InputError: wrong shape or dtype (convert float images with ``np.clip(...).astype``
            yourself: no silent rescaling happens here), or an unknown extension.
        DataFileError: the file cannot be written.
    """
    return _atomic_write(path, image_file_bytes(path, rgb, jpeg_quality=jpeg_quality))


def image_file_bytes(path: str | os.PathLike[str], rgb: NDArray[Any], *, jpeg_quality: int = 95) -> bytes:
    """The bytes [`write_image`][vpp4dc.io.write_image] writes to ``path`` (PNG or JPEG by its extension; see there)."""
    p = Path(os.fspath(path))
    ext = _IMAGE_EXTENSIONS.get(p.suffix.lower())
    if ext is None:
        raise InputError(
            f"path: {p} has extension {p.suffix or '(none)'!r}; write_image writes "
            f"{tuple(_IMAGE_EXTENSIONS)}"
        )
    arr = np.asarray(rgb)
    if arr.dtype != np.uint8:
        raise InputError(f"rgb: dtype {arr.dtype}, expected uint8 (0..255)")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)):
        raise InputError(f"rgb: expected shape (H, W, 3) or (H, W), got {arr.shape}")
    if arr.size == 0:
        raise InputError(f"rgb: image is empty, shape {arr.shape}")
    if not 0 <= int(jpeg_quality) <= 100:
        raise InputError(f"jpeg_quality: must be in 0..100, got {jpeg_quality!r}")
    bgr = arr if arr.ndim == 2 else np.ascontiguousarray(arr[:, :, ::-1])
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if ext == ".jpg" else []
    ok, buf = cv2.imencode(ext, bgr, params)
    if not ok:  # pragma: no cover - OpenCV encodes every uint8 1/3-channel image
        raise DataFileError(f"{p}: OpenCV failed to encode the image as {ext}")
    return bytes(buf.tobytes())


# --------------------------------------------------------------------------- PFM


def _parse_pfm(p: Path, data: bytes) -> NDArray[np.float32]:
    # Header: magic, width, height, scale: whitespace-separated tokens (normally 3 lines);
    # exactly one whitespace byte separates the scale from the raster.
    tokens: list[bytes] = []
    i, n = 0, len(data)
    while len(tokens) < 4:
        while i < n and data[i : i + 1].isspace():
            i += 1
        start = i
        while i < n and not data[i : i + 1].isspace():
            i += 1
        if start == i or i >= n or i - start > 64:
            raise DataFileError(f"{p}: not a PFM file (incomplete or malformed header)")
        tokens.append(data[start:i])
    i += 1  # the single whitespace byte ending the header
    magic = tokens[0]
    if magic not in (b"Pf", b"PF"):
        raise DataFileError(f"{p}: not a PFM file (magic {magic[:8]!r}, expected b'Pf' or b'PF')")
    try:
        width, height = int(tokens[1]), int(tokens[2])
        scale = float(tokens[3])
    except ValueError:
        raise DataFileError(f"{p}: malformed PFM header {b' '.join(tokens)!r}") from None
    if width <= 0 or height <= 0:
        raise DataFileError(f"{p}: PFM header gives size {width}x{height}; both must be > 0")
    if not np.isfinite(scale) or scale == 0:
        raise DataFileError(f"{p}: PFM scale {scale!r} must be a finite non-zero number")
    channels = 3 if magic == b"PF" else 1
    count = width * height * channels
    available = n - i
    if available < count * 4:
        raise DataFileError(
            f"{p}: PFM raster is truncated: {width}x{height}x{channels} needs {count * 4} bytes, "
            f"file has {max(available, 0)}"
        )
    dtype = np.dtype("<f4") if scale < 0 else np.dtype(">f4")
    raster = np.frombuffer(data, dtype=dtype, count=count, offset=i)
    shape = (height, width) if channels == 1 else (height, width, 3)
    # PFM stores rows bottom-to-top: flip to the usual top-to-bottom order.
    return np.ascontiguousarray(raster.reshape(shape)[::-1]).astype(np.float32)


def read_pfm(path: str | os.PathLike[str]) -> NDArray[np.float32]:
    """Read a Portable Float Map.

    Both byte orders are read (negative scale = little-endian, positive = big-endian); rows,
    stored bottom-to-top in the file, are returned top-to-bottom. Values are returned as
    stored, NaN and inf included (use [`read_depth`][vpp4dc.io.read_depth] for a cleaned depth map).

    Returns:
        float32 ``(H, W)`` for a grey ``Pf`` file, ``(H, W, 3)`` for a colour ``PF`` file.

    Raises:
        MissingFileError: ``path`` does not exist.
        DataFileError: empty, not a PFM, malformed header or truncated raster.
    """
    p, data = _read_bytes(path)
    return _parse_pfm(p, data)


def _pfm_bytes(array: Any, name: str, *, little_endian: bool) -> bytes:
    arr = _as_numeric_array(array, name)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim == 2:
        magic = b"Pf"
    elif arr.ndim == 3 and arr.shape[2] == 3:
        magic = b"PF"
    else:
        raise InputError(f"{name}: expected shape (H, W) or (H, W, 3) for PFM, got {arr.shape}")
    height, width = arr.shape[:2]
    dtype = np.dtype("<f4") if little_endian else np.dtype(">f4")
    raster = np.ascontiguousarray(arr[::-1], dtype=dtype)  # bottom row first
    scale = b"-1.0" if little_endian else b"1.0"
    header = magic + b"\n" + f"{width} {height}".encode() + b"\n" + scale + b"\n"
    return header + raster.tobytes()


def write_pfm(
    path: str | os.PathLike[str], array: NDArray[Any], *, little_endian: bool = True
) -> Path:
    """Write a Portable Float Map atomically.

    Args:
        path: target file (written exactly there; no extension is added).
        array: ``(H, W)`` / ``(H, W, 1)`` (grey ``Pf``) or ``(H, W, 3)`` (colour ``PF``),
            any real numeric dtype; stored as float32, NaN/inf kept as they are.
        little_endian: byte order of the raster (scale -1.0 for little, +1.0 for big endian).

    Returns:
        The path written.

    Raises:
        InputError: wrong shape, empty array or non-numeric dtype.
        DataFileError: the file cannot be written.
    """
    return _atomic_write(path, _pfm_bytes(array, "array", little_endian=little_endian))


# --------------------------------------------------------------------------- depth


def read_depth(
    path: str | os.PathLike[str], *, format: str | None = None, invalid: Literal["zero", "error"] = "zero"
) -> NDArray[np.float32]:
    """Read a depth map in metres.

    Args:
        path: the depth file.
        format: one of `DEPTH_FORMATS` (``"kitti"``, ``"mm"``, ``"npy"``, ``"npz"``,
            ``"pfm"``); None picks it from the extension (``.png`` -> ``"kitti"``, ``.npy``,
            ``.npz``, ``.pfm``). NYU-style millimetre PNGs need ``format="mm"``.
        invalid: what NaN, inf and negative values in a float file become: ``"zero"`` (0 =
            no measurement; ground-truth files mark missing pixels so) or ``"error"`` (a
            [`DataFileError`][vpp4dc.errors.DataFileError] counting them, as the API refuses them in a sparse depth
            array; ``vpp4dc complete --sparse`` and folder datasets' ``sparse/`` read so).

    Returns:
        float32 ``(H, W)`` depth in metres, ``0`` = no measurement. For ``"kitti"`` values
        are ``uint16 / 256``, for ``"mm"`` ``uint16 / 1000``. For the float formats, NaN, inf
        and negative values are turned into ``0`` (``invalid="zero"``). An npz file is read
        from key ``depth``, or from its only array; a ``(H, W, 1)`` array is squeezed.

    Raises:
        InputError: ``format`` is not a known format name.
        MissingFileError: ``path`` does not exist.
        DataFileError: empty, truncated or undecodable file; unknown extension; a PNG that is
            not 16-bit single-channel; a float file with an integer dtype or the wrong shape;
            NaN/inf/negative values with ``invalid="error"``.
    """
    if invalid not in ("zero", "error"):
        raise InputError(f"invalid: expected 'zero' or 'error', got {invalid!r}")
    p = Path(os.fspath(path))
    fmt = _resolve_format(p, format, writing=False)
    p, data = _read_bytes(p)
    if fmt in _PNG_SCALES:
        return _read_png_depth(p, data, fmt)
    if fmt == "pfm":
        arr = _parse_pfm(p, data)
        if arr.ndim == 3:
            raise DataFileError(
                f"{p}: declared format 'pfm' is a depth map, but the file is a colour 'PF' "
                "PFM with 3 channels; expected grey 'Pf' (use read_pfm for colour files)"
            )
        return _clean_depth(arr, p, "the PFM file", invalid)
    if fmt == "npy":
        try:
            arr = np.load(_pyio.BytesIO(data), allow_pickle=False)
        except Exception as exc:  # numpy's parsers raise many kinds (ValueError, TokenError, BadZipFile...)
            raise DataFileError(f"{p}: cannot be read as a .npy array ({type(exc).__name__}: {exc})") from None
        if not isinstance(arr, np.ndarray):
            raise DataFileError(f"{p}: declared format 'npy' but the file is an .npz archive")
        return _clean_depth(arr, p, "the array", invalid)
    return _read_npz_depth(p, data, invalid)


def _read_png_depth(p: Path, data: bytes, fmt: str) -> NDArray[np.float32]:
    """[`read_depth`][vpp4dc.io.read_depth] of a 16-bit PNG's bytes: ``uint16 / scale`` metres (``fmt`` kitti or mm)."""
    img = _decode_image(p, data)
    if img.dtype != np.uint16 or _channels(img) != 1:
        raise DataFileError(
            f"{p}: declared format {fmt!r} needs a 16-bit single-channel PNG, but the file "
            f"is {img.dtype} with {_channels(img)} channel(s)"
        )
    if img.ndim == 3:
        img = img[:, :, 0]
    return (img.astype(np.float32) / np.float32(_PNG_SCALES[fmt])).astype(np.float32)


def _read_npz_depth(p: Path, data: bytes, invalid: str) -> NDArray[np.float32]:
    """[`read_depth`][vpp4dc.io.read_depth] of an ``.npz`` file's bytes (key ``depth``, or its only array)."""
    try:
        loaded = np.load(_pyio.BytesIO(data), allow_pickle=False)
    except Exception as exc:
        raise DataFileError(f"{p}: cannot be read as an .npz archive ({type(exc).__name__}: {exc})") from None
    if isinstance(loaded, np.ndarray):
        raise DataFileError(f"{p}: declared format 'npz' but the file is a single .npy array")
    with loaded as npz:
        keys = list(npz.files)
        if "depth" in keys:
            key = "depth"
        elif len(keys) == 1:
            key = keys[0]
        else:
            raise DataFileError(
                f"{p}: npz archive has no 'depth' array and {len(keys)} arrays "
                f"{keys[:10]}; expected key 'depth' or exactly one array"
            )
        try:
            arr = npz[key]
        except Exception as exc:  # a corrupt member: zlib.error, BadZipFile, TokenError, ValueError...
            why = f"array {key!r} in the archive is unreadable ({exc})"
            raise DataFileError(f"{p}: {why}") from None
    return _clean_depth(arr, p, f"array {key!r}", invalid)


def _depth_png_bytes(depth: NDArray[np.float64], fmt: str) -> bytes:
    scale = _PNG_SCALES[fmt]
    valid = depth > 0
    q = np.rint(depth * scale)
    if valid.any():
        qmax = float(q[valid].max())
        if qmax > 65535:
            limit = 65535 / scale
            raise InputError(
                f"depth: maximum {float(depth[valid].max()):g} m cannot be stored in a {fmt!r} "
                f"PNG (uint16 in {_PNG_UNITS[fmt]}, largest depth {limit:.3f} m); use format "
                "'npy', 'npz' or 'pfm' for larger depths"
            )
    out = np.zeros(depth.shape, dtype=np.uint16)
    # Clip valid values to >= 1 so a tiny but valid depth never turns into 'no measurement'.
    out[valid] = np.clip(q[valid], 1, 65535).astype(np.uint16)
    ok, buf = cv2.imencode(".png", out)
    if not ok:  # pragma: no cover - OpenCV encodes every uint16 grey image
        raise DataFileError(f"OpenCV failed to encode a {out.shape} uint16 PNG")
    return buf.tobytes()


def write_depth(
    path: str | os.PathLike[str], depth: NDArray[Any], *, format: str | None = None
) -> Path:
    """Write a depth map in metres atomically; the inverse of [`read_depth`][vpp4dc.io.read_depth].

    Args:
        path: target file, written exactly there (no extension is appended); missing parent
            directories are created.
        depth: ``(H, W)`` (or ``(H, W, 1)``) depth in metres, any real numeric dtype, ``0`` =
            no measurement. NaN, inf and negative values are written as ``0``.
        format: as in [`read_depth`][vpp4dc.io.read_depth]; None picks it from the extension.

    Encoding:
        ``"kitti"`` stores ``round(depth * 256)`` and ``"mm"`` ``round(depth * 1000)`` as
        uint16, with valid depths clipped to at least 1 so they never read back as "no
        measurement". Depths too large for uint16 (above 65535/256 = 255.996 m for kitti,
        65.535 m for mm) raise instead of wrapping. ``"npy"``, ``"npz"`` (key ``depth``) and
        ``"pfm"`` (grey, little-endian) store float32 metres exactly.

    Returns:
        The path written.

    Raises:
        InputError: bad ``format`` name, wrong shape, empty array, non-numeric dtype, or a
            depth too large for the PNG encoding.
        DataFileError: unknown extension with ``format=None``, or the file cannot be written.
    """
    return _atomic_write(path, depth_file_bytes(path, depth, format=format))


def depth_file_bytes(path: str | os.PathLike[str], depth: NDArray[Any], *, format: str | None = None) -> bytes:
    """The bytes [`write_depth`][vpp4dc.io.write_depth] writes to ``path`` (same arguments, encoding and errors)."""
    p = Path(os.fspath(path))
    fmt = _resolve_format(p, format, writing=True)
    d = _as_depth_array(depth)
    if fmt in _PNG_SCALES:
        return _depth_png_bytes(d, fmt)
    f32 = d.astype(np.float32)
    f32[~np.isfinite(f32)] = 0.0  # values beyond the float32 range
    if fmt == "pfm":
        return _pfm_bytes(f32, "depth", little_endian=True)
    buf = _pyio.BytesIO()
    if fmt == "npy":
        np.save(buf, f32, allow_pickle=False)
    else:
        np.savez_compressed(buf, depth=f32)
    return buf.getvalue()


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB blocks (for weights and model records).

    Each version of a file (path, size, modification time in ns) is hashed once per process:
    checking a weights file on every load or every resumed record costs a ``stat``.
    """
    import hashlib

    st = os.stat(os.fspath(path))
    key = (os.path.realpath(os.fspath(path)), st.st_size, st.st_mtime_ns)
    if key not in _SHA256_CACHE:
        digest = hashlib.sha256()
        with open(os.fspath(path), "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
        _SHA256_CACHE[key] = digest.hexdigest()
    return _SHA256_CACHE[key]


_SHA256_CACHE: dict[tuple[str, int, int], str] = {}


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically (temporary file + ``os.replace``)."""
    return _atomic_write(path, text.encode("utf-8"))


def write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file + ``os.replace``; mode from the umask)."""
    return _atomic_write(path, bytes(data))
