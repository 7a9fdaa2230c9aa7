"""Point clouds: a completed depth map as a coloured PLY, and PLY files as sparse input.

[`write_ply`][vpp4dc.pointcloud.write_ply] back-projects an ``(H, W)`` depth map in metres through the camera
(pixel ``(u, v)`` at depth ``z`` -> ``X = (u - cx) z / fx``, ``Y = (v - cy) z / fy``,
``Z = z``, the inverse of [`project_points`][vpp4dc.geometry.conversions.project_points]) and writes a
**binary little-endian PLY 1.0** (``docs/formats.md``) with one vertex per valid pixel:

```text
ply
format binary_little_endian 1.0
comment written by vpp4dc (camera frame, metres)
element vertex N
property float x
property float y
property float z
property uchar red        (with an image)
property uchar green
property uchar blue
property float confidence (with a confidence map)
end_header
<N packed records of 12 (+3) (+4) bytes>
```

Open3D, MeshLab, CloudCompare and ``plyfile`` read it. The points are in the camera frame
(x right, y down, z forward, metres) or, given the camera-from-sensor
[`Extrinsics`][vpp4dc.geometry.camera.Extrinsics] (the transform ``complete --points ... --extrinsics`` uses),
in the sensor's frame: ``X_sensor = R^T (X_cam - T)``.

[`read_ply`][vpp4dc.pointcloud.read_ply] reads the vertices of any PLY 1.0 file (``ascii``, ``binary_little_endian``
or ``binary_big_endian``; other elements such as faces are skipped), so ``complete --points
cloud.ply`` completes a frame from a point cloud as from an ``.npy`` of points.

```pycon
>>> import numpy as np
>>> from vpp4dc.geometry.camera import Intrinsics
>>> pts, (rows, cols) = depth_to_points(np.full((2, 2), 2.0, np.float32), Intrinsics(1.0, 1.0, 0.5, 0.5))
>>> pts[0].tolist(), rows.tolist(), cols.tolist()
([-1.0, -1.0, 2.0], [0, 0, 1, 1], [0, 1, 0, 1])

```
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import DataFileError, InputError, MissingFileError
from vpp4dc.geometry.camera import Extrinsics, Intrinsics

__all__ = ["PLY_TYPES", "PointCloud", "depth_to_points", "ply_bytes", "read_ply", "write_ply"]

#: The scalar types of the PLY 1.0 specification (both spellings) and their numpy codes.
PLY_TYPES: dict[str, str] = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}

#: A PLY header longer than this is no PLY header (a binary file, a missing ``end_header``).
MAX_HEADER_BYTES = 1 << 20

_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@attrs.frozen(eq=False)
class PointCloud:
    """The vertices of a PLY file (see [`read_ply`][vpp4dc.pointcloud.read_ply]).

    Attributes:
        points: ``(N, 3)`` x, y, z as stored (float64 for float properties; an integer type
            when all three are integers, whose unit the caller must give).
        colors: ``(N, 3)`` uint8 red, green, blue, or None when the file has none.
        properties: every scalar vertex property by name, ``(N,)`` each, as stored.
        format: ``"ascii"``, ``"binary_little_endian"`` or ``"binary_big_endian"``.
    """

    points: NDArray[Any]
    colors: NDArray[np.uint8] | None
    properties: dict[str, NDArray[Any]]
    format: str


def _as_extrinsics(extrinsics: Any) -> Extrinsics | None:
    if extrinsics is None or isinstance(extrinsics, Extrinsics):
        return extrinsics
    if isinstance(extrinsics, np.ndarray) or isinstance(extrinsics, (list, tuple)):
        return Extrinsics.from_matrix(extrinsics)
    raise InputError(f"extrinsics: expected None, an Extrinsics or a 4x4 camera-from-sensor matrix, got "
                     f"{type(extrinsics).__name__}")


def _check_stride(stride: Any) -> int:
    if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
        raise InputError(f"stride: must be an integer >= 1 (keep every stride-th row and column), got {stride!r}")
    return int(stride)


def _checked_depth(depth: Any, intrinsics: Any) -> NDArray[np.float64]:
    """``(H, W)`` float64 depth (m) of a completed depth map: NaN and 0 mean none; negative or
    infinite values are errors."""
    if not isinstance(intrinsics, Intrinsics):
        raise InputError(f"intrinsics: expected a vpp4dc Intrinsics (e.g. Intrinsics.from_matrix(K)), got "
                         f"{type(intrinsics).__name__}")
    arr = np.asarray(depth)
    if arr.ndim != 2 or arr.dtype == np.bool_ or arr.dtype.kind not in "fiu":
        raise InputError(f"depth: expected a numeric (H, W) depth map in metres, got shape {arr.shape} dtype {arr.dtype}")
    z = arr.astype(np.float64)
    bad = np.isinf(z) | (z < 0)
    if bad.any():
        raise InputError(f"depth: {int(bad.sum())} pixels are negative or infinite (NaN or 0 mean no depth)")
    intrinsics.check_image(z.shape, "intrinsics")
    return z


def depth_to_points(
    depth: Any, intrinsics: Intrinsics, *, stride: int = 1, extrinsics: Any = None, mask: Any = None
) -> tuple[NDArray[np.float32], tuple[NDArray[np.int64], NDArray[np.int64]]]:
    """Back-project the valid pixels of a depth map: ``(points, (rows, cols))``.

    Args:
        depth: ``(H, W)`` metres; NaN or 0 = no depth (not back-projected).
        intrinsics: the camera of the depth map.
        stride: keep every ``stride``-th row and column (1 = every pixel).
        extrinsics: camera-from-sensor [`Extrinsics`][vpp4dc.geometry.camera.Extrinsics] (or its 4x4
            matrix): the points are then in the sensor's frame; None: the camera frame.
        mask: optional ``(H, W)`` bool, the pixels to keep (besides a valid depth).

    Returns:
        ``(N, 3)`` float32 metres, and the ``(N,)`` row and column of each point's pixel (row-major order).

    Raises:
        InputError: a depth that is not ``(H, W)`` numeric, negative or infinite depths,
            intrinsics that do not fit it, a bad stride, mask or extrinsics.
    """
    z = _checked_depth(depth, intrinsics)
    step = _check_stride(stride)
    extr = _as_extrinsics(extrinsics)
    keep = np.zeros(z.shape, dtype=bool)
    keep[::step, ::step] = True
    with np.errstate(invalid="ignore"):
        keep &= np.isfinite(z) & (z > 0)
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != z.shape or m.dtype != np.bool_:
            raise InputError(f"mask: expected a bool array of shape {z.shape}, got {m.dtype} {m.shape}")
        keep &= m
    rows, cols = np.nonzero(keep)
    zz = z[rows, cols]
    xyz = np.stack([(cols - intrinsics.cx) * zz / intrinsics.fx, (rows - intrinsics.cy) * zz / intrinsics.fy, zz], axis=1)
    if extr is not None:
        xyz = (xyz - extr.T) @ extr.R  # R^T (X - T), row-wise
    return xyz.astype(np.float32), (rows.astype(np.int64), cols.astype(np.int64))


def _colours(image: Any, shape: tuple[int, int]) -> NDArray[np.uint8]:
    from vpp4dc.validation import as_image, same_shape

    img = as_image(image, "image")
    same_shape(img.shape, shape, "image", "depth")
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _checked_confidence(confidence: Any, shape: tuple[int, int]) -> NDArray[np.float32]:
    c = np.asarray(confidence)
    if c.shape != shape or c.dtype == np.bool_ or c.dtype.kind not in "fiu":
        raise InputError(f"confidence: expected a numeric array of shape {shape} (the depth's), got {c.dtype} {c.shape}")
    c = c.astype(np.float32)
    with np.errstate(invalid="ignore"):
        bad = np.isinf(c) | (c < 0) | (c > 1)
    if bad.any():
        raise InputError(f"confidence: {int(bad.sum())} values outside [0, 1] (NaN = no confidence)")
    return c


def ply_bytes(
    depth: Any, intrinsics: Intrinsics, image: Any = None, confidence: Any = None, *,
    min_confidence: float | None = None, stride: int = 1, extrinsics: Any = None,
) -> tuple[bytes, int]:
    """The binary little-endian PLY of [`write_ply`][vpp4dc.pointcloud.write_ply] and its number of vertices."""
    z = _checked_depth(depth, intrinsics)
    shape = (z.shape[0], z.shape[1])
    colours = None if image is None else _colours(image, shape)
    conf = None if confidence is None else _checked_confidence(confidence, shape)
    mask = None
    if min_confidence is not None:
        if conf is None:
            raise InputError("min_confidence: needs a confidence map")
        if isinstance(min_confidence, bool) or not isinstance(min_confidence, (int, float, np.number)) \
                or not np.isfinite(min_confidence) or not 0 <= min_confidence <= 1:
            raise InputError(f"min_confidence: must be a number in [0, 1], got {min_confidence!r}")
        with np.errstate(invalid="ignore"):
            mask = conf >= min_confidence  # NaN confidence: dropped
    xyz, (rows, cols) = depth_to_points(z, intrinsics, stride=stride, extrinsics=extrinsics, mask=mask)
    if len(xyz) == 0:
        why = f" with confidence >= {min_confidence:g}" if min_confidence is not None else ""
        raise InputError(f"depth: no pixel with a finite depth > 0{why} (stride {stride}): the point cloud would be empty")
    fields: list[tuple[str, str]] = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colours is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if conf is not None:
        fields.append(("confidence", "<f4"))
    body = np.empty(len(xyz), dtype=np.dtype(fields))
    for i, axis in enumerate("xyz"):
        body[axis] = xyz[:, i]
    if colours is not None:
        for i, channel in enumerate(("red", "green", "blue")):
            body[channel] = colours[rows, cols, i]
    if conf is not None:
        body["confidence"] = conf[rows, cols]
    names = {"<f4": "float", "u1": "uchar"}
    frame = "sensor frame (camera-from-sensor extrinsics inverted)" if extrinsics is not None else "camera frame"
    header = ["ply", "format binary_little_endian 1.0", f"comment written by vpp4dc ({frame}, metres)",
              f"element vertex {len(body)}"] + [f"property {names[t]} {n}" for n, t in fields] + ["end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + body.tobytes(), len(body)


def write_ply(
    path: str | os.PathLike[str], depth: Any, intrinsics: Intrinsics, image: Any = None, confidence: Any = None,
    min_confidence: float | None = None, stride: int = 1, extrinsics: Any = None,
) -> int:
    """Write a depth map as a coloured point cloud (binary little-endian PLY), atomically.

    Args:
        path: the ``.ply`` file (replaced atomically when it exists).
        depth: ``(H, W)`` metres; NaN or 0 = no depth (no vertex).
        intrinsics: the depth map's camera.
        image: optional ``(H, W, 3)`` RGB (uint8, uint16 or float 0..255) or ``(H, W)`` grey:
            the vertex colours (``red green blue`` uchar); None: no colour properties.
        confidence: optional ``(H, W)`` values in [0, 1] (NaN = none): a ``confidence`` float
            property per vertex.
        min_confidence: keep only pixels whose confidence is at least this (needs ``confidence``).
        stride: keep every ``stride``-th row and column.
        extrinsics: camera-from-sensor [`Extrinsics`][vpp4dc.geometry.camera.Extrinsics] (or 4x4 matrix): write
            the points in the sensor's frame; None: the camera frame.

    Returns:
        The number of vertices written.

    Raises:
        InputError: bad arrays (shapes, negative or infinite depth, confidence outside [0, 1]),
            ``min_confidence`` without confidence, or no vertex left.
        OutputError: the file cannot be written (nothing is left half-written).
    """
    from vpp4dc.io import write_bytes

    data, n = ply_bytes(depth, intrinsics, image, confidence, min_confidence=min_confidence, stride=stride,
                        extrinsics=extrinsics)
    write_bytes(path, data)
    return n


@attrs.frozen
class _Element:
    name: str
    count: int
    properties: list[tuple[str, str, str | None]]  # (name, numpy code, list count code or None)


def _header(p: Path, data: bytes) -> tuple[str, list[_Element], int]:
    """``(format, elements, offset of the body)`` of a PLY file's header."""
    if not re.match(rb"ply\r?\n", data[:5]):
        raise DataFileError(f"{p}: not a PLY file (it must start with the line 'ply')")
    match = re.search(rb"(?:^|\n)end_header[ \t]*\r?\n", data[:MAX_HEADER_BYTES])
    if match is None:
        raise DataFileError(f"{p}: PLY header without 'end_header' in its first {MAX_HEADER_BYTES} bytes")
    try:
        lines = data[: match.start()].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise DataFileError(f"{p}: the PLY header is not ASCII text") from None
    fmt: str | None = None
    elements: list[_Element] = []
    for number, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3 and words[1] in _FORMATS and words[2] == "1.0" and fmt is None:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and re.fullmatch(r"\d{1,12}", words[2]):
            elements.append(_Element(words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            elements[-1].properties.append(_property(p, words, number))
        else:
            raise DataFileError(f"{p}: PLY header line {number} not understood: {line[:80]!r} (expected format "
                                "ascii|binary_little_endian|binary_big_endian 1.0, element NAME COUNT, property TYPE NAME)")
    if fmt is None:
        raise DataFileError(f"{p}: PLY header has no 'format ... 1.0' line")
    for e in elements:
        names = [n for n, _, _ in e.properties]
        if len(set(names)) != len(names):
            raise DataFileError(f"{p}: PLY element {e.name!r} declares a property twice ({names})")
    return fmt, elements, match.end()


def _property(p: Path, words: list[str], number: int) -> tuple[str, str, str | None]:
    if len(words) == 3 and words[1] in PLY_TYPES:
        return words[2], PLY_TYPES[words[1]], None
    if len(words) == 5 and words[1] == "list" and words[2] in PLY_TYPES and words[3] in PLY_TYPES \
            and PLY_TYPES[words[2]][0] in "iu":
        return words[4], PLY_TYPES[words[3]], PLY_TYPES[words[2]]
    raise DataFileError(f"{p}: PLY header line {number}: bad property {' '.join(words)[:80]!r} (types: "
                        f"{', '.join(sorted(set(PLY_TYPES)))})")


def _binary_element(p: Path, data: bytes, offset: int, e: _Element, order: str) -> tuple[NDArray[Any] | None, int]:
    """``(records or None for an element with list properties, offset after it)``."""
    if all(c is None for _, _, c in e.properties):
        dtype = np.dtype([(n, order + t) for n, t, _ in e.properties])
        size = dtype.itemsize * e.count
        if size > len(data) - offset:
            raise DataFileError(f"{p}: PLY body truncated: element {e.name!r} declares {e.count} records of "
                                f"{dtype.itemsize} bytes, {len(data) - offset} bytes are left")
        return np.frombuffer(data, dtype=dtype, count=e.count, offset=offset), offset + size
    for _ in range(e.count):  # list properties: walk record by record
        for _, t, c in e.properties:
            size = np.dtype(t).itemsize
            if c is not None:
                if offset + np.dtype(c).itemsize > len(data):
                    raise DataFileError(f"{p}: PLY body truncated in element {e.name!r}")
                n = int(np.frombuffer(data, dtype=order + c, count=1, offset=offset)[0])
                offset += np.dtype(c).itemsize
                if n < 0:
                    raise DataFileError(f"{p}: PLY element {e.name!r} has a list of negative length {n}")
                size *= n
            offset += size
            if offset > len(data):
                raise DataFileError(f"{p}: PLY body truncated in element {e.name!r}")
    return None, offset


def _ascii_vertices(p: Path, data: bytes, offset: int, elements: list[_Element]) -> NDArray[Any]:
    lines = [line for line in data[offset:].split(b"\n") if line.strip()]
    start = 0
    for e in elements:
        if e.name == "vertex":
            break
        start += e.count
    vertex = next(e for e in elements if e.name == "vertex")
    if any(c is not None for _, _, c in vertex.properties):
        raise DataFileError(f"{p}: ascii PLY vertices with list properties are not supported")
    rows = lines[start : start + vertex.count]
    if len(rows) < vertex.count:
        raise DataFileError(f"{p}: PLY body truncated: {vertex.count} vertices declared, {len(rows)} lines found")
    width = len(vertex.properties)
    try:
        table = [[float(v) for v in row.split()] for row in rows]
    except ValueError:
        table = []
    if len(table) != vertex.count or any(len(row) != width for row in table):
        raise DataFileError(f"{p}: ascii PLY vertex lines must hold {width} numbers each")
    values = np.array(table, dtype=np.float64).reshape(vertex.count, width)
    out = np.empty(vertex.count, dtype=np.dtype([(n, t) for n, t, _ in vertex.properties]))
    for i, (n, t, _) in enumerate(vertex.properties):
        col = values[:, i]
        if np.dtype(t).kind in "iu":
            info = np.iinfo(np.dtype(t))
            if not np.isfinite(col).all() or (col != np.rint(col)).any() or (col < info.min).any() or (col > info.max).any():
                raise DataFileError(f"{p}: ascii PLY property {n!r} is of type {np.dtype(t)} but holds values "
                                    "that are not integers of that range")
        with np.errstate(over="ignore", invalid="ignore"):  # a float beyond float32 becomes inf (no point)
            out[n] = col
    return out


def _read_file(path: str | os.PathLike[str]) -> tuple[Path, bytes]:
    p = Path(os.fspath(path))
    if not p.exists():
        raise MissingFileError(f"{p}: no such file")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise DataFileError(f"{p}: cannot be read ({exc.strerror or exc})") from None
    if not data:
        raise DataFileError(f"{p}: file is empty (0 bytes)")
    return p, data


def read_ply(path: str | os.PathLike[str]) -> PointCloud:
    """The vertices of a PLY 1.0 file (``ascii``, ``binary_little_endian`` or
    ``binary_big_endian``): ``x y z`` at least, ``red green blue`` and other scalar
    properties when present; other elements (faces, edges) are skipped.

    Raises:
        MissingFileError: no such file.
        DataFileError: not a PLY file, a header it cannot parse, no ``vertex`` element with
            ``x``, ``y`` and ``z`` scalar properties, or a body shorter than the header declares.
    """
    p, data = _read_file(path)
    fmt, elements, offset = _header(p, data)
    if not any(e.name == "vertex" for e in elements):
        raise DataFileError(f"{p}: PLY file has no 'vertex' element")
    order = _FORMATS[fmt]
    if order is None:
        records = _ascii_vertices(p, data, offset, elements)
    else:
        for e in elements:
            found, offset = _binary_element(p, data, offset, e, order)
            if e.name == "vertex":
                if found is None:
                    raise DataFileError(f"{p}: binary PLY vertices with list properties are not supported")
                records = found
                break
    names = records.dtype.names or ()
    missing = [a for a in "xyz" if a not in names]
    if missing:
        raise DataFileError(f"{p}: PLY vertices have no {', '.join(missing)} property (they have {', '.join(names)})")
    props = {n: np.asarray(records[n]).astype(records.dtype[n].newbyteorder("="), copy=True) for n in names}
    xyz = np.stack([props["x"], props["y"], props["z"]], axis=1)
    if xyz.dtype.kind == "f":
        with np.errstate(over="ignore", invalid="ignore"):
            xyz = xyz.astype(np.float64)
    colours = None
    if all(c in props for c in ("red", "green", "blue")):
        rgb = np.stack([props["red"], props["green"], props["blue"]], axis=1).astype(np.float64)
        if records.dtype["red"].kind == "f" and np.nanmax(rgb, initial=0.0) <= 1.0:
            rgb = rgb * 255.0  # float colours are 0..1 by convention
        colours = np.clip(np.nan_to_num(np.rint(rgb)), 0, 255).astype(np.uint8)
    return PointCloud(points=xyz, colors=colours, properties=props, format=fmt)
