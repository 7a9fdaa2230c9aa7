"""Export the torch matchers to ONNX, with the model description the ``onnx`` matcher reads.

The exported graph is the network between padding and cropping. Its inputs are every input the
network reads, each named in the [`ModelDescription`][vpp4dc.matching.model_description.ModelDescription]:

- ``left``, ``right``: (N, 3, H, W) float32 RGB in 0..255;
- ``context`` (the RGB-context variant, ``context_variant=True``): (N, 3, H, W) the real RGB;
- ``hints`` (``init_from_hints=True``): (N, 1, H, W) float32 px, the hints' virtual disparity
  map *after* the interpolation the network was trained with (``hints_init``: nearest or
  linear, done by the ``onnx`` matcher in numpy with the same core function the torch matcher
  uses, so both feed the network the same start);

and the output ``disparity`` (N, 1, H, W) float32 in pixels, positive, left-referenced. The
iterations are unrolled (``iters``). With ``dynamic=True`` N, H and W are symbolic (H and W
must stay multiples of the divisor, 32); otherwise N is symbolic and H x W fixed.

An option the graph cannot represent (``mixed_precision``) is refused, never dropped; a shipped
weights tag (``weights="vpp-synth"``) resolves to its packaged file with its card's options.
The files are written with the core's atomic writer (ordinary permissions, from the umask).

After writing, [`export_onnx`][vpp4dc_torch.export.export_onnx] verifies the model (``verify=True``, the default): it runs
the conformance kit ([`vpp4dc.testing.check_matcher`][vpp4dc.testing.check_matcher]) on ``onnx`` with the new model and
compares ONNX Runtime with torch on small frames (hints and context included; a dynamic model at
two sizes, so a size frozen into the graph by the trace is caught). On a failure
it **removes** both files and raises [`PluginError`][vpp4dc.errors.PluginError] naming what disagreed
(export again with ``verify=False`` / ``--no-verify`` to keep an unverified model for
debugging). An accuracy check (``constant_shift``, ``virtual_pattern_plane``) that the torch
matcher fails as well is a property of the weights, not of the export: it is reported, not fatal.

Uses the TorchScript-based exporter of ``torch.onnx`` (opset 17, where GridSample exists),
which needs no package beyond torch; ``onnx``, when installed, embeds the description in the
model's metadata and checks the graph.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import attrs
import numpy as np
import torch
from numpy.typing import NDArray

from vpp4dc.errors import DataFileError, InputError, PluginError
from vpp4dc.io import file_sha256, write_bytes, write_text
from vpp4dc.matching.model_description import METADATA_KEY, ModelDescription, sidecar_path
from vpp4dc.validation import check_memory

#: Registry names of the matchers that can be exported.
EXPORTABLE = ("raft-stereo", "igev-stereo")
#: ONNX opset of the exported graphs (GridSample needs >= 16).
OPSET = 17
#: Largest |ONNX - torch| disparity difference (px) the verification accepts.
TOLERANCE_PX = 1e-3
#: Options an exported graph cannot represent, with why (refused, never silently dropped).
UNREPRESENTABLE = {
    "mixed_precision": "the exported graph runs in float32 (CUDA autocast is not part of it); leave it out",
}
#: Estimated peak memory of tracing (bytes): a fixed part plus a part per traced pixel; the peak RSS
#: growth of exporting raft-stereo vpp-synth was 155, 246 and 625 MB at 64x96, 256x320 and 512x640.
EXPORT_OVERHEAD_BYTES = 300_000_000
EXPORT_BYTES_PER_PIXEL = 2000
#: Conformance checks that measure the weights' accuracy rather than the runtime's contract.
ACCURACY_CHECKS = ("constant_shift", "virtual_pattern_plane")


@runtime_checkable
class ExportableMatcher(Protocol):
    """A torch matcher that can be exported: the plain module and what the model description needs."""

    def export_module(self, iters: int | None = None) -> torch.nn.Module:
        """``(left, right[, context][, hints])`` -> (N, 1, H, W) disparity px (keyword names as described)."""
        ...

    def export_description(self) -> dict[str, Any]:
        """``name``, ``context`` and ``hints`` (input names or None), ``hints_init``, ``divisor``, ``pad_mode``."""
        ...


@attrs.frozen
class Verification:
    """What the check after an export found.

    Attributes:
        checks: ``(check, status, message)`` of each conformance check run on the ONNX model.
        max_diff_px: largest |ONNX - torch| disparity on the comparison frames, pixels.
        frames: ``(H, W)`` of every comparison frame (a dynamic model: two), at least one.
        notes: accuracy checks both runtimes fail (the weights', not the export's, property).
    """

    checks: tuple[tuple[str, str, str], ...]
    max_diff_px: float
    frames: tuple[tuple[int, int], ...] = attrs.field(validator=attrs.validators.min_len(1))
    notes: tuple[str, ...] = ()

    @property
    def frame(self) -> tuple[int, int]:
        """``(H, W)`` of the last (largest) comparison frame."""
        return self.frames[-1]

    @property
    def passed(self) -> int:
        return sum(1 for _, status, _ in self.checks if status == "pass")


@attrs.frozen
class ExportResult:
    """What [`export_onnx`][vpp4dc_torch.export.export_onnx] wrote: the model, its description file and the description itself."""

    model: Path
    description_file: Path
    description: ModelDescription
    seconds: float
    verification: Verification | None = None


def _check_options(options: dict[str, Any] | None, iters: int | None) -> dict[str, Any]:
    opts = dict(options or {})
    for key in ("weights", "device"):
        if key in opts:
            raise InputError(f"export: give {key} as its own argument, not in the options")
    for key, why in UNREPRESENTABLE.items():
        if opts.get(key):
            raise InputError(f"export: option {key}={opts[key]!r} cannot be represented in an ONNX graph: {why}")
    if iters is not None:
        if isinstance(iters, bool) or not isinstance(iters, int) or iters < 1:
            raise InputError(f"export: iters must be an integer >= 1, got {iters!r}")
        opts["iters"] = iters
    return opts


def _resolve_weights(matcher: str, weights: str | os.PathLike[str], opts: dict[str, Any]) -> tuple[Path, dict[str, Any]]:
    """The weights file and the options, a shipped tag (``vpp-synth``) resolved with its card's options."""
    if matcher == "raft-stereo":
        from .pretrained import resolve_options

        merged = resolve_options(matcher, {**opts, "weights": os.fspath(weights)})
        path = Path(merged.pop("weights"))
    else:
        merged, path = dict(opts), Path(weights)
    if not path.is_file():
        raise DataFileError(f"export: weights {os.fspath(weights)!r} is neither a file nor a shipped weights name")
    return path, merged


def _check_outputs(output: str | os.PathLike[str], weights: Path, overwrite: bool) -> tuple[Path, Path]:
    out = Path(output)
    if out.suffix != ".onnx":
        raise InputError(f"export: the output must be a .onnx file, got {out}")
    desc_path = sidecar_path(out)
    for p in (out, desc_path):
        if p.exists() and p.resolve() == weights.resolve():
            raise DataFileError(f"export: {p} is the weights file; refusing to overwrite it")
        if p.exists() and not overwrite:
            raise DataFileError(f"export: {p} exists; pass overwrite=True (--overwrite) to replace it")
    if not out.parent.is_dir():
        raise DataFileError(f"export: output folder {out.parent} does not exist")
    return out, desc_path


def _check_size(divisor: int, height: int, width: int) -> None:
    for key, value in (("height", height), ("width", width)):
        if isinstance(value, bool) or not isinstance(value, int) or value < divisor or value % divisor:
            up = max(divisor, -(-int(value) // divisor) * divisor) if isinstance(value, int) else divisor
            raise InputError(f"export: {key}={value!r} must be a positive multiple of {divisor} (e.g. {up})")


def export_memory_bytes(height: int, width: int) -> int:
    """Estimated peak memory (bytes) of tracing a matcher at ``height`` x ``width`` px (one frame):
    `EXPORT_OVERHEAD_BYTES` + `EXPORT_BYTES_PER_PIXEL` per pixel."""
    return EXPORT_OVERHEAD_BYTES + EXPORT_BYTES_PER_PIXEL * int(height) * int(width)


def _describe(m: Any, matcher: str, weights: Path, opts: dict[str, Any], *, dynamic: bool, height: int,
              width: int) -> ModelDescription:
    """The description of the export of ``m``; raises if the export would drop an input ``m`` reads."""
    info = m.export_description()
    desc = ModelDescription(
        name=info["name"], left="left", right="right", context=info["context"], hints=info.get("hints"),
        hints_init=info.get("hints_init"), output="disparity", layout="NCHW", color="rgb",
        input_range=(0.0, 255.0), mean=(0.0,), std=(1.0,), disparity_sign=1, disparity_scale=1.0,
        divisor=int(m.info.divisor), dynamic=dynamic, height=height, width=width, pad_mode=info["pad_mode"],
        max_disparity=m.info.max_disparity,
        source=(f"vpp4dc export {matcher} {json.dumps(opts, sort_keys=True)}; weights {weights.name} sha256 "
                f"{file_sha256(weights)}; torch {torch.__version__}; opset {OPSET}"),
    )
    for what, reads, has in (("the RGB context (uses_context)", m.info.uses_context, desc.context),
                             ("the hints (uses_hints)", m.info.uses_hints, desc.hints)):
        if reads and not has:
            raise PluginError(f"export: {matcher} reads {what} but its export has no input for it; refusing "
                              "to write a graph that drops an input")
    return desc


class _NamedInputs(torch.nn.Module):
    """Positional graph inputs -> the export module's keyword arguments (``left``, ``right``, ...)."""

    def __init__(self, module: torch.nn.Module, names: Sequence[str]) -> None:
        super().__init__()
        self.module, self.names = module, list(names)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.module(**dict(zip(self.names, inputs)))  # type: ignore[no-any-return]


def _trace(module: torch.nn.Module, desc: ModelDescription, height: int, width: int) -> bytes:
    """The ONNX bytes of ``module`` traced at ``height`` x ``width``, the description in its metadata."""
    names = desc.input_names
    gen = np.random.default_rng(0)
    # images (1, 3, H, W) in 0..255, the hints map (1, 1, H, W) in 0..32 px
    shapes = {n: ((1, 1, height, width), 32.0) if n == desc.hints else ((1, 3, height, width), 255.0) for n in names}
    dummy = tuple(torch.from_numpy(gen.uniform(0, high, shape).astype(np.float32)) for shape, high in shapes.values())
    axes = {n: ({0: "batch", 2: "height", 3: "width"} if desc.dynamic else {0: "batch"}) for n in names + [desc.output]}
    with tempfile.TemporaryDirectory(prefix="vpp4dc-export-") as folder:
        tmp = os.path.join(folder, "model.onnx")
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # the tracer's and the exporter's own notices
            torch.onnx.export(_NamedInputs(module, names).eval(), dummy, tmp, dynamo=False, opset_version=OPSET,
                              input_names=names, output_names=[desc.output], dynamic_axes=axes,
                              do_constant_folding=True)
        data = Path(tmp).read_bytes()
    onnx: Any
    try:
        import onnx
    except ImportError:
        return data
    proto = onnx.load_from_string(data)
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(desc.to_dict())
    try:
        onnx.checker.check_model(proto)
    except onnx.checker.ValidationError as exc:  # pragma: no cover - exporter bug
        raise PluginError(f"export: the exported graph fails the ONNX checker: {exc}") from None
    return bytes(proto.SerializeToString())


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
    verify: bool = True,
    tolerance_px: float = TOLERANCE_PX,
) -> ExportResult:
    """Export a torch matcher to ``output`` (.onnx), write its description beside it, verify both.

    Args:
        matcher: ``"raft-stereo"`` or ``"igev-stereo"`` (see `EXPORTABLE`).
        weights: local checkpoint of the matcher, or a shipped weights name (``"vpp-synth"``:
            its file and its card's options, e.g. the RGB context and the hints' start).
        height: the traced input height in pixels, a multiple of 32 (for a static model, the
            one height it accepts; smaller frames are padded up to it at run time).
        width: the traced input width in pixels, likewise.
        output: the ``.onnx`` file to write; the description goes to the same path with ``.json``.
        dynamic: symbolic height and width (any multiple of 32 at run time).
        iters: GRU iterations unrolled into the graph (default: the matcher's / the card's).
        options: further matcher options, e.g. ``{"config": "realtime"}`` or
            ``{"context_variant": True}``; one the graph cannot represent raises.
        overwrite: replace existing output files (never the weights).
        verify: after writing, run the conformance kit on the model and compare it with torch
            on a small frame (see the module docstring); on a failure both files are removed.
        tolerance_px: the largest |ONNX - torch| disparity difference ``verify`` accepts.

    Raises:
        InputError: unknown matcher, sizes not multiples of 32, bad or unrepresentable options, or a
            traced size whose estimated memory ([`export_memory_bytes`][vpp4dc_torch.export.export_memory_bytes]) exceeds the available.
        DataFileError: the output exists (without ``overwrite``) or would replace the weights.
        PluginError: the verification failed (the files are removed).
    """
    from vpp4dc.matching.registry import create_matcher

    if matcher not in EXPORTABLE:
        raise InputError(f"export: {matcher!r} cannot be exported; exportable matchers: {list(EXPORTABLE)}")
    opts = _check_options(options, iters)
    weights_file, opts = _resolve_weights(matcher, weights, opts)
    out, desc_path = _check_outputs(output, weights_file, overwrite)
    m = create_matcher(matcher, weights=str(weights_file), device="cpu", **opts)
    if not isinstance(m, ExportableMatcher):
        raise PluginError(f"export: matcher {matcher!r} ({type(m).__name__}) has no export_module/export_description")
    _check_size(int(m.info.divisor), height, width)
    check_memory(export_memory_bytes(height, width), f"export: tracing {matcher} at {height}x{width}",
                 "trace at a smaller --height/--width; with --dynamic the traced size is only the example and "
                 "the model runs at any size (multiples of 32)")
    desc = _describe(m, matcher, weights_file, opts, dynamic=dynamic, height=height, width=width)
    t0 = time.perf_counter()
    data = _trace(m.export_module(), desc, height, width)
    write_bytes(out, data)
    write_text(desc_path, desc.to_json())
    result = ExportResult(model=out, description_file=desc_path, description=desc, seconds=time.perf_counter() - t0)
    if not verify:
        return result
    try:
        report = verify_export(out, m, tolerance_px=tolerance_px)
    except BaseException:
        out.unlink(missing_ok=True)
        desc_path.unlink(missing_ok=True)
        raise
    return attrs.evolve(result, verification=report)


def _comparison_frame(h: int, w: int) -> dict[str, NDArray[np.float32]]:
    """A textured pair shifted by 5 px, an unrelated RGB context and 5 % hints (NaN elsewhere)
    that are off by up to 2 px, so a network that starts from them has to move (a model that
    only echoes its start, or runs fewer iterations, does not pass as the torch one)."""
    g = np.random.default_rng(17)
    left = g.uniform(0, 255, (h, w, 3)).astype(np.float32)
    hints = np.full((h, w), np.nan, np.float32)
    where = g.random((h, w)) < 0.05
    hints[where] = g.uniform(3.0, 7.0, int(where.sum())).astype(np.float32)
    return dict(left=left, right=np.roll(left, -5, axis=1), context=g.uniform(0, 255, (h, w, 3)).astype(np.float32),
                hints=hints)


def max_disparity_difference(a: NDArray[np.floating[Any]], b: NDArray[np.floating[Any]]) -> float:
    """Max |a - b| (px) of two disparity maps of one shape: where both are finite, and where only
    one is (a value within rounding of 0 on the other side of the NaN-for-negative test), its value."""
    if a.shape != b.shape:
        raise InputError(f"disparity maps of shapes {a.shape} and {b.shape} cannot be compared")
    fa, fb = np.isfinite(a), np.isfinite(b)
    both = fa & fb
    one = np.where(fa, a, b)[fa ^ fb]
    diff = float(np.abs(a - b)[both].max()) if both.any() else 0.0
    return max(diff, float(np.abs(one).max()) if one.size else 0.0)


def verify_export(model: str | os.PathLike[str], torch_matcher: Any, *, tolerance_px: float = TOLERANCE_PX) -> Verification:
    """Check an exported ``model`` against the ``torch_matcher`` it was exported from.

    Runs the conformance kit on ``onnx`` with ``model`` (every contract check must pass, except
    ``odd_sizes`` for a static model, which refuses larger frames; an accuracy check may fail
    only where the torch matcher fails it too) and compares the two
    on a small frame, a dynamic model on two frames of different padded sizes (context and hints
    passed as ``info`` asks): max difference <= ``tolerance_px``.

    Raises:
        PluginError: naming the failed checks or the difference found.
    """
    from vpp4dc.matching.registry import create_matcher
    from vpp4dc.testing import check_matcher

    on = create_matcher("onnx", model=os.fspath(model))
    d: ModelDescription = getattr(on, "description")  # the onnx matcher's (not part of the protocol)
    expected = {} if d.dynamic else {"odd_sizes": f"a static {d.height}x{d.width} model refuses larger inputs"}
    results = check_matcher("onnx", options={"model": os.fspath(model)}, on_fail="return", expected_failures=expected)
    failed = [r for r in results if r.status == "fail"]
    notes: list[str] = []
    accuracy = [r.check for r in failed if r.check in ACCURACY_CHECKS]
    if accuracy:
        torch_results = check_matcher(torch_matcher, checks=accuracy, on_fail="return")
        both = {r.check for r in torch_results if r.status == "fail"}
        notes = [f"{c}: fails with torch as well (the weights' accuracy, not the export)" for c in sorted(both)]
        failed = [r for r in failed if r.check not in both]
    if failed:
        raise PluginError(f"export: {model} fails the conformance kit (vpp4dc test-matcher onnx --matcher-options "
                          f"'{{\"model\": \"{model}\"}}'): " + "; ".join(f"{r.check}: {r.message}" for r in failed))
    # a dynamic model is compared at two sizes that pad to different multiples of 32, so a size
    # the trace froze into the graph (it runs only at the traced size) cannot pass unseen
    sizes = [(60, 90), (124, 250)] if d.dynamic or d.height is None or d.width is None else \
        [(max(d.height - 4, 8), max(d.width - 6, 8))]
    diff = 0.0
    for h, w in sizes:
        frame = _comparison_frame(h, w)
        kw = dict(context=frame["context"] if on.info.uses_context else None,
                  hints=frame["hints"] if on.info.uses_hints else None)
        diff = max(diff, max_disparity_difference(on.compute(frame["left"], frame["right"], **kw),
                                                  torch_matcher.compute(frame["left"], frame["right"], **kw)))
        if not diff <= tolerance_px:
            raise PluginError(f"export: ONNX Runtime and torch disagree on a {h}x{w} frame by up to {diff:.3g} px "
                              f"(tolerance {tolerance_px:g} px)")
    checks = tuple((r.check, r.status, r.message) for r in results)
    return Verification(checks=checks, max_diff_px=diff, frames=tuple(sizes), notes=tuple(notes))
