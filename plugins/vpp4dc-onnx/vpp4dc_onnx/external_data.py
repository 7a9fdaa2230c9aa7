"""Check an ONNX model's external-data references before ONNX Runtime opens any of them.

A tensor of an ONNX model may keep its bytes in another file (``data_location = EXTERNAL``, the
file named by the ``location`` entry of ``external_data``, relative to the model's folder).
A crafted model can point that at ``../../secret``, at an absolute path or at a symlink that
leaves the folder; some onnxruntime versions read such a file into a tensor. vpp4dc checks every
reference itself, whatever the runtime does: [`check_external_data`][vpp4dc_onnx.external_data.check_external_data] reads the model's
protobuf with a minimal wire-format reader (no ``onnx`` package needed, nothing decoded but the
fields on the way to a tensor) and raises [`PluginError`][vpp4dc.errors.PluginError] for a location
that is empty, absolute, has a ``..`` component, contains a NUL, resolves (symlinks followed)
outside the model's folder, does not exist, or whose ``offset``/``length`` do not fit the file.

Tensors are looked for where ONNX keeps them: graph initializers and sparse initializers, node
attributes (``t``, ``tensors``, ``sparse_tensor(s)``), subgraphs of attributes (``g``, ``graphs``,
nested up to `MAX_DEPTH` levels), functions and training-info graphs.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path

from vpp4dc.errors import PluginError

__all__ = ["MAX_DEPTH", "check_external_data", "external_locations"]

#: Largest serialised protobuf (bytes): protobuf's own limit.
MAX_PROTOBUF = 2**31 - 1
#: Deepest nesting of subgraphs (an ``If`` inside a ``Loop`` ...) accepted.
MAX_DEPTH = 64

# message kind -> {field number: message kind of that (length-delimited) field}
_CHILDREN: dict[str, dict[int, str]] = {
    "model": {7: "graph", 20: "training", 25: "function"},
    "training": {1: "graph", 2: "graph"},
    "function": {7: "node"},
    "graph": {1: "node", 5: "tensor", 15: "sparse"},
    "node": {5: "attribute"},
    "attribute": {5: "tensor", 6: "graph", 10: "tensor", 11: "graph", 22: "sparse", 23: "sparse"},
    "sparse": {1: "tensor", 2: "tensor"},
}
_TENSOR_NAME, _TENSOR_EXTERNAL, _TENSOR_LOCATION = 8, 13, 14
_EXTERNAL = 1  # TensorProto.DataLocation.EXTERNAL


def _varint(buf: memoryview, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if pos >= len(buf) or shift > 63:
            raise ValueError("truncated or overlong varint")
        byte = buf[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, pos
        shift += 7


def _fields(buf: memoryview) -> Iterator[tuple[int, int, int | memoryview]]:
    """``(field number, wire type, value)`` of one message; length-delimited values as views."""
    pos = 0
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
            yield field, wire, value
        elif wire == 2:
            size, pos = _varint(buf, pos)
            if pos + size > len(buf):
                raise ValueError("a field runs past the end of its message")
            yield field, wire, buf[pos:pos + size]
            pos += size
        elif wire in (1, 5):
            pos += 8 if wire == 1 else 4
            if pos > len(buf):
                raise ValueError("truncated fixed-size field")
        else:
            raise ValueError(f"wire type {wire} (groups are not used by ONNX)")


def _tensor_external(buf: memoryview) -> tuple[str, dict[str, str]] | None:
    """``(tensor name, external_data entries)`` when the tensor's data is external, else None."""
    name, entries, external = "", {}, False
    for field, wire, value in _fields(buf):
        if field == _TENSOR_NAME and isinstance(value, memoryview):
            name = bytes(value).decode("utf-8", "replace")
        elif field == _TENSOR_LOCATION and wire == 0:
            external = value == _EXTERNAL
        elif field == _TENSOR_EXTERNAL and isinstance(value, memoryview):
            entry = {k: bytes(v).decode("utf-8", "replace") for k, w, v in _fields(value) if isinstance(v, memoryview)}
            entries[entry.get(1, "")] = entry.get(2, "")
    return (name, entries) if external or entries else None


def external_locations(data: bytes | memoryview) -> list[tuple[str, dict[str, str]]]:
    """``(tensor name, {key: value})`` of every tensor of a serialised ModelProto with external data.

    Raises:
        ValueError: the bytes are not a well-formed protobuf, or subgraphs nest deeper than
            `MAX_DEPTH`.
    """
    found: list[tuple[str, dict[str, str]]] = []
    stack: list[tuple[str, memoryview, int]] = [("model", memoryview(data), 0)]
    while stack:
        kind, buf, depth = stack.pop()
        if kind == "tensor":
            hit = _tensor_external(buf)
            if hit is not None:
                found.append(hit)
            continue
        if depth > MAX_DEPTH:
            raise ValueError(f"subgraphs nested more than {MAX_DEPTH} levels deep")
        children = _CHILDREN[kind]
        for field, wire, value in _fields(buf):
            if wire == 2 and field in children and isinstance(value, memoryview):
                child = children[field]
                stack.append((child, value, depth + (child == "graph")))
    return found


def _check_location(model: Path, tensor: str, entries: dict[str, str]) -> None:
    where = f"onnx: {model}: tensor {tensor!r} keeps its data in an external file"
    location = entries.get("location", "")
    if not location:
        raise PluginError(f"{where} but names no location")
    if "\0" in location:
        raise PluginError(f"{where} whose location contains a NUL character")
    if os.path.isabs(location) or location.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", location):
        raise PluginError(f"{where} at the absolute path {location!r}; external data must lie in the model's "
                          "folder (a relative location)")
    if ".." in re.split(r"[\\/]", location):
        raise PluginError(f"{where} at {location!r}, which leaves the model's folder ('..')")
    folder = model.absolute().parent.resolve()
    target = (folder / location).resolve()
    if not target.is_relative_to(folder):
        raise PluginError(f"{where} at {location!r}, which resolves (symlinks followed) to {target}, outside "
                          f"the model's folder {folder}")
    if not target.is_file():
        raise PluginError(f"{where} at {location!r}, which does not exist (or is not a file) in {folder}")
    size = target.stat().st_size
    try:
        offset = int(entries.get("offset", "0") or 0)
        length = int(entries["length"]) if entries.get("length") else size - offset
    except ValueError:
        raise PluginError(f"{where} at {location!r} with a non-integer offset or length") from None
    if offset < 0 or length < 0 or offset + length > size:
        raise PluginError(f"{where} at {location!r}: offset {offset} + length {length} do not fit the file "
                          f"({size} bytes)")


def check_external_data(model: str | os.PathLike[str]) -> int:
    """Check every external-data reference of the ONNX file ``model`` (see the module docstring).

    Returns the number of tensors with external data (0 for a self-contained model).

    Raises:
        PluginError: an unsafe or broken reference, or a file that is not a readable protobuf.
    """
    path = Path(model)
    try:
        size = path.stat().st_size
        if size > MAX_PROTOBUF:
            raise PluginError(f"onnx: {path} is {size / 2**30:.1f} GiB; an ONNX protobuf is at most 2 GiB (larger "
                              "models keep their weights in external data files)")
        data = path.read_bytes()
    except OSError as exc:
        raise PluginError(f"onnx: {path} cannot be read ({exc.strerror or exc})") from None
    if not data:
        raise PluginError(f"onnx: {path} is empty, not an ONNX model")
    if b"location" not in data:  # no external_data entry can name a file: nothing to check
        return 0
    try:
        found = external_locations(data)
    except ValueError as exc:
        raise PluginError(f"onnx: {path} is not a well-formed ONNX model: {exc}") from None
    for tensor, entries in found:
        _check_location(path, tensor, entries)
    return len(found)
