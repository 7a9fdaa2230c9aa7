"""Export the torch matchers to ONNX, with the model description the ``onnx`` matcher reads.

The exported graph is the network between padding and cropping: inputs ``left``, ``right``
(and ``context`` for the RGB-context variant), each (N, 3, H, W) float32 RGB in 0..255, and
the output ``disparity`` (N, 1, H, W) float32 in pixels, positive, left-referenced. The
iterations are unrolled (``iters``). With ``dynamic=True`` N, H and W are symbolic (H and W
must stay multiples of the divisor, 32); otherwise N is symbolic and H x W fixed.

Uses the TorchScript-based exporter of ``torch.onnx`` (opset 17, where GridSample exists),
which needs no package beyond torch; ``onnx``, when installed, embeds the description in the
model's metadata and checks the graph.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import attrs
import numpy as np
import torch

from vpp4dc.errors import DataFileError, InputError, PluginError
from vpp4dc.io import file_sha256, write_text
from vpp4dc.matching.model_description import METADATA_KEY, ModelDescription, sidecar_path

#: Registry names of the matchers that can be exported.
EXPORTABLE = ("raft-stereo", "igev-stereo")
#: ONNX opset of the exported graphs (GridSample needs >= 16).
OPSET = 17


@runtime_checkable
class ExportableMatcher(Protocol):
    """A torch matcher that can be exported: the plain module and what the model description needs."""

    def export_module(self, iters: int | None = None) -> torch.nn.Module:
        """``(left, right[, context])`` (N, 3, H, W) 0..255 -> (N, 1, H, W) disparity px."""
        ...

    def export_description(self) -> dict[str, Any]:
        """``name``, ``context`` (input name or None), ``divisor``, ``pad_mode``."""
        ...


@attrs.frozen
class ExportResult:
    """What :func:`export_onnx` wrote: the model, its description (and the description itself)."""

    model: Path
    description_file: Path
    description: ModelDescription
    seconds: float


def export_onnx(
    matcher: str,
    *,
    weights: str | os.PathLike[str],
    height: int,
    width: int,
    output: str | os.PathLike[str],
    dynamic: bool = False,
    iters: int | None = None,
    options: dict[str, Any] | None = None,
    overwrite: bool = False,
) -> ExportResult:
    """Export a torch matcher to ``output`` (.onnx) and write its description beside it.

    Args:
        matcher: ``"raft-stereo"`` or ``"igev-stereo"`` (see :data:`EXPORTABLE`).
        weights: local checkpoint of the matcher.
        height: the traced input height in pixels, a multiple of 32 (for a static model, the
            one height it accepts; smaller frames are padded up to it at run time).
        width: the traced input width in pixels, likewise.
        output: the ``.onnx`` file to write; the description goes to the same path with ``.json``.
        dynamic: symbolic height and width (any multiple of 32 at run time).
        iters: GRU iterations unrolled into the graph (default: the matcher's default).
        options: further matcher options, e.g. ``{"config": "realtime"}`` or
            ``{"context_variant": True}``.
        overwrite: replace existing output files (never the weights).

    Raises:
        InputError: unknown matcher, sizes not multiples of 32, bad options.
        DataFileError: the output exists (without ``overwrite``) or would replace the weights.
    """
    import time

    from vpp4dc.matching.registry import create_matcher

    if matcher not in EXPORTABLE:
        raise InputError(f"export: {matcher!r} cannot be exported; exportable matchers: {list(EXPORTABLE)}")
    opts = dict(options or {})
    for key in ("weights", "device"):
        if key in opts:
            raise InputError(f"export: give {key} as its own argument, not in the options")
    if iters is not None:
        if isinstance(iters, bool) or not isinstance(iters, int) or iters < 1:
            raise InputError(f"export: iters must be an integer >= 1, got {iters!r}")
        opts["iters"] = iters
    out = Path(output)
    if out.suffix != ".onnx":
        raise InputError(f"export: the output must be a .onnx file, got {out}")
    desc_path = sidecar_path(out)
    for p in (out, desc_path):
        if p.exists() and Path(weights).exists() and p.resolve() == Path(weights).resolve():
            raise DataFileError(f"export: {p} is the weights file; refusing to overwrite it")
        if p.exists() and not overwrite:
            raise DataFileError(f"export: {p} exists; pass overwrite=True (--overwrite) to replace it")
    if not out.parent.is_dir():
        raise DataFileError(f"export: output folder {out.parent} does not exist")
    m = create_matcher(matcher, weights=str(weights), device="cpu", **opts)
    if not isinstance(m, ExportableMatcher):
        raise PluginError(f"export: matcher {matcher!r} ({type(m).__name__}) has no export_module/export_description")
    divisor = int(m.info.divisor)
    for key, value in (("height", height), ("width", width)):
        if isinstance(value, bool) or not isinstance(value, int) or value < divisor or value % divisor:
            up = max(divisor, -(-int(value) // divisor) * divisor) if isinstance(value, int) else divisor
            raise InputError(f"export: {key}={value!r} must be a positive multiple of {divisor} (e.g. {up})")
    module = m.export_module()
    info = m.export_description()
    names = ["left", "right"] + (["context"] if info["context"] else [])
    gen = np.random.default_rng(0)
    dummy = tuple(torch.from_numpy(gen.uniform(0, 255, (1, 3, height, width)).astype(np.float32)) for _ in names)
    axes: dict[str, dict[int, str]] = {}
    for name in names + ["disparity"]:
        axes[name] = {0: "batch", 2: "height", 3: "width"} if dynamic else {0: "batch"}

    t0 = time.perf_counter()
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent)
    os.close(fd)
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # the tracer's and the exporter's own notices
            torch.onnx.export(module, dummy, tmp, dynamo=False, opset_version=OPSET, input_names=names,
                              output_names=["disparity"], dynamic_axes=axes, do_constant_folding=True)
        desc = ModelDescription(
            name=info["name"], left="left", right="right", context=info["context"], output="disparity",
            layout="NCHW", color="rgb", input_range=(0.0, 255.0), mean=(0.0,), std=(1.0,),
            disparity_sign=1, disparity_scale=1.0, divisor=divisor, dynamic=dynamic, height=height, width=width,
            pad_mode=info["pad_mode"], max_disparity=m.info.max_disparity,
            source=(f"vpp4dc export {matcher} {json.dumps(opts, sort_keys=True)}; weights sha256 "
                    f"{file_sha256(weights)}; torch {torch.__version__}; opset {OPSET}"),
        )
        onnx: Any
        try:
            import onnx
        except ImportError:
            onnx = None
        if onnx is not None:
            proto = onnx.load(tmp)
            entry = proto.metadata_props.add()
            entry.key, entry.value = METADATA_KEY, json.dumps(desc.to_dict())
            try:
                onnx.checker.check_model(proto)
            except onnx.checker.ValidationError as exc:  # pragma: no cover - exporter bug
                raise PluginError(f"export: the exported graph fails the ONNX checker: {exc}") from None
            onnx.save(proto, tmp)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    write_text(desc_path, desc.to_json())
    return ExportResult(model=out, description_file=desc_path, description=desc,
                        seconds=time.perf_counter() - t0)
