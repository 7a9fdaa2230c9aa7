"""The ``onnx`` matcher: a stereo model exported to ONNX, run with ONNX Runtime.

Everything the graph needs is read from its [`ModelDescription`][vpp4dc.matching.model_description.ModelDescription]:
input names, layout, colour order, value range and normalisation, context input, hints
input (and the interpolation that fills it), output sign and scale, divisor and whether sizes
are dynamic. Padding (to the divisor, or up to a
static model's size), cropping back and the float-pixel contract (NaN where the output is
negative or not finite) happen here, so any stereo model fits vpp4dc's
[`StereoMatcher`][vpp4dc.matching.matcher.StereoMatcher] protocol.

Session options (why: ``docs/onnx.md``): full graph optimisation (``ORT_ENABLE_ALL``: constant
folding, node fusions, layout transforms for the CPU kernels), intra-op threads = the CPUs this
process may run on (``os.sched_getaffinity``; ONNX Runtime's own default counts the machine's
cores, which oversubscribes a container or a ``taskset``), one inter-op thread with sequential
execution (a stereo network is one chain of nodes), the CPU memory arena and memory-pattern
planning on (the unrolled iterations allocate the same tensors again and again). The default
provider ``"auto"`` takes CUDA when this onnxruntime has it (nodes it cannot run fall back to
the CPU), else the CPU.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError, MissingFileError, PluginError
from vpp4dc.matching.matcher import MatcherInfo, check_batch
from vpp4dc.matching.model_description import (
    METADATA_KEY,
    ModelDescription,
    read_description,
    sidecar_path,
)
from vpp4dc.projection.pattern import luminance
from vpp4dc.validation import check_memory, fitting_batch, process_cpus, round_up

from .external_data import check_external_data
from .shipped import resolve_model

#: Estimated runtime memory per padded input pixel and frame (bytes): the peak RSS growth of the
#: shipped RAFT-Stereo small was 1800, 1675 and 1320 B/px at 128x160, 256x320 and 384x512.
BYTES_PER_PIXEL = 2000
#: Disparity (px) of the synthetic pair of the self-check, and the largest static model it runs.
SELF_CHECK_SHIFT = 4
SELF_CHECK_MAX_PIXELS = 512 * 512

#: Short provider names accepted by ``providers=`` (ONNX Runtime's full names work too).
PROVIDERS = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
    "openvino": "OpenVINOExecutionProvider",
    "coreml": "CoreMLExecutionProvider",
    "dml": "DmlExecutionProvider",
}


def _resolve_providers(providers: str | Sequence[str], available: Sequence[str]) -> list[str]:
    wanted = [providers] if isinstance(providers, str) else list(providers)
    if not wanted:
        raise InputError("onnx: providers must name at least one execution provider")
    out = []
    for p in wanted:
        full = PROVIDERS.get(str(p).lower(), str(p))
        if full not in available:
            raise InputError(f"onnx: execution provider {p!r} ({full}) is not available in this onnxruntime; "
                             f"available: {list(available)}")
        out.append(full)
    if "CPUExecutionProvider" not in out:  # nodes a GPU provider cannot run fall back to the CPU
        out.append("CPUExecutionProvider")
    return out


def session_options(ort: Any, threads: int | None) -> Any:
    """The ``SessionOptions`` of every session (see the module docstring and docs/onnx.md for why)."""
    options = ort.SessionOptions()
    options.log_severity_level = 3
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.intra_op_num_threads = process_cpus() if threads is None else threads
    options.inter_op_num_threads = 1
    options.enable_cpu_mem_arena = True
    options.enable_mem_pattern = True
    return options


def diagnose_self_check(shift: int, median: Any) -> str:
    """What a self-check shows to be wrong with a description, or "" when nothing is shown.

    ``median(disparity, swap=False)`` is the median signed output (px, NaN when under half of it
    is finite) on a synthetic pair of that disparity, the views swapped with ``swap``. A result
    within half of ``shift`` passes. Otherwise the description is blamed only on evidence: the
    output is a consistent multiple ``k`` != 1 of the disparity at ``shift`` and at twice it
    (sign or scale wrong), or swapping the views gives the right disparity (left/right swapped).
    A model that is merely inaccurate on the synthetic pairs (untrained weights, a network that
    follows its hints) is not refused: that is the weights' property, not the description's.
    """
    m1 = median(shift)
    if math.isfinite(m1) and abs(m1 - shift) <= 0.5 * shift:
        return ""
    m2 = median(2 * shift)
    if math.isfinite(m1) and math.isfinite(m2) and abs(m1) > 0.1 * shift:
        k1, k2 = m1 / shift, m2 / (2 * shift)
        if abs(k2 - k1) <= 0.2 * abs(k1) and abs(k1 - 1) > 0.5:
            what = "disparity_sign is probably wrong" if k1 < 0 else "disparity_scale is probably wrong"
            return (f"its output is {k1:.3g} x the disparity ({m1:.3g} px for {shift} px, {m2:.3g} px for "
                    f"{2 * shift} px): {what} (multiply disparity_sign * disparity_scale by {1 / k1:.3g})")
    ms = median(shift, swap=True)
    if math.isfinite(ms) and abs(ms - shift) <= 0.5 * shift:
        return (f"with the views swapped it returns {ms:.3g} px for {shift} px (as given: {m1:.3g} px): left and "
                f"right are probably swapped in the description")
    return ""


def _dims(shape: Sequence[Any]) -> list[int | None]:
    return [d if isinstance(d, int) and d > 0 else None for d in shape]


class ONNXMatcher:
    """vpp4dc matcher running a stereo ONNX model with ONNX Runtime.

    Args:
        model: the local ``.onnx`` file, or the name of a model shipped in this distribution
            (``"vpp-synth"``: the network of vpp4dc-torch's ``vpp-synth`` weights, sha256-checked;
            see [`vpp4dc_onnx.shipped`][vpp4dc_onnx.shipped]).
        description: the model description: a JSON file path, a dict, or None to read
            ``model.json`` beside the model, else the model's ``"vpp4dc"`` metadata.
        providers: execution provider(s), in order of preference: ``"auto"`` (default: CUDA
            when this onnxruntime has it, else the CPU), ``"cpu"``, ``"cuda"``, ``"tensorrt"``, ...
            or ONNX Runtime's full names. The CPU provider is always appended as the fallback
            for nodes another provider cannot run.
        threads: intra-op threads of the CPU provider (None: the CPUs this process may use).
        device_id: GPU index for the CUDA / TensorRT providers.
        self_check: after loading, run the model on a small synthetic pair with a known
            disparity (`SELF_CHECK_SHIFT` px; the hints at that disparity when the model
            reads them) and refuse it when the result shows the description to be wrong: a
            consistent wrong sign or scale, or left/right swapped ([`diagnose_self_check`][vpp4dc_onnx.matcher.diagnose_self_check];
            a merely inaccurate model is loaded). Costs one inference at about 64 x 96 (three
            when it fails; 0.45 s for the shipped vpp-synth on one CPU thread); False skips it.

    Before ONNX Runtime opens the file, every external-data reference in it is checked
    ([`vpp4dc_onnx.external_data.check_external_data`][vpp4dc_onnx.external_data.check_external_data]: nothing outside the model's folder).
    Before each run the memory it needs is estimated ([`memory_bytes`][vpp4dc_onnx.matcher.ONNXMatcher.memory_bytes]) and a run that does
    not fit the available memory is refused with the estimate.

    Raises:
        MissingFileError: the model or description file does not exist.
        PluginError: the file is not an ONNX model, or the graph does not match its description.
        InputError: bad options (unknown provider, bad description).
    """

    def __init__(self, *, model: str | os.PathLike[str], description: str | os.PathLike[str] | Mapping[str, Any] | None = None,
                 providers: str | Sequence[str] = "auto", threads: int | None = None, device_id: int = 0,
                 self_check: bool = True) -> None:
        import onnxruntime as ort  # type: ignore[import-untyped]  # ships no type information

        if model is None or str(model) == "":
            raise InputError("onnx: model=... is required: the local path of a .onnx file (see `vpp4dc export`) "
                             "or a shipped model name (vpp-synth)")
        path = resolve_model(model)
        if not path.is_file():
            raise MissingFileError(f"onnx: model file {path} does not exist")
        if not isinstance(self_check, bool):
            raise InputError(f"onnx: self_check must be true or false, got {self_check!r}")
        check_external_data(path)  # before the runtime reads any file the model names
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise InputError(f"onnx: threads must be an integer >= 1 or None, got {threads!r}")
        available = ort.get_available_providers()
        wanted = (["cuda"] if "CUDAExecutionProvider" in available else ["cpu"]) if providers == "auto" else providers
        chosen = _resolve_providers(wanted, available)
        options = session_options(ort, threads)
        provider_options = [{"device_id": int(device_id)} if p in ("CUDAExecutionProvider", "TensorrtExecutionProvider")
                            else {} for p in chosen]
        try:
            self.session = ort.InferenceSession(str(path), sess_options=options, providers=chosen,
                                                provider_options=provider_options)
        except Exception as exc:  # onnxruntime raises its own Fail / InvalidProtobuf / InvalidGraph
            first = str(exc).strip().splitlines()[0][:300] if str(exc).strip() else type(exc).__name__
            raise PluginError(f"onnx: {path} is not a model ONNX Runtime can load: {first}") from None
        self.path = path
        self.description = self._find_description(description)
        self._init_args: dict[str, Any] = dict(model=str(model), description=self.description.to_dict(),
                                               providers=providers, threads=threads, device_id=device_id,
                                               self_check=self_check)
        self._check_graph()
        self.providers = list(self.session.get_providers())
        d = self.description
        self._info = MatcherInfo(
            name="onnx", description=f"ONNX Runtime: {d.name} ({', '.join(self.providers)})",
            max_disparity=d.max_disparity, divisor=d.divisor, uses_context=d.context is not None,
            uses_hints=d.hints is not None,
        )
        if self_check:
            self._self_check()

    # ------------------------------------------------------------------ description and graph
    def _find_description(self, given: str | os.PathLike[str] | Mapping[str, Any] | None) -> ModelDescription:
        if isinstance(given, Mapping):
            return ModelDescription.from_dict(given, where="onnx: description")
        if given is not None:
            return read_description(given)
        side = sidecar_path(self.path)
        if side.is_file():
            return read_description(side)
        meta = self.session.get_modelmeta().custom_metadata_map
        if METADATA_KEY in meta:
            return ModelDescription.from_json(meta[METADATA_KEY], where=f"onnx: {self.path} metadata {METADATA_KEY!r}")
        raise PluginError(
            f"onnx: {self.path} has no vpp4dc model description: write {side.name} beside it "
            f"(see docs/onnx.md) or pass description=...; is it a stereo model exported with `vpp4dc export`?")

    def _check_graph(self) -> None:
        d = self.description
        inputs = {i.name: i for i in self.session.get_inputs()}
        outputs = {o.name: o for o in self.session.get_outputs()}
        wanted = d.input_names
        missing = [n for n in wanted if n not in inputs]
        if missing:
            raise PluginError(f"onnx: {self.path}: the description names input(s) {missing} the graph does not have "
                              f"(graph inputs: {list(inputs)}); not the stereo model the description is for?")
        extra = [n for n in inputs if n not in wanted]
        if extra:
            raise PluginError(f"onnx: {self.path}: graph input(s) {extra} are not described "
                              f"(described: {wanted}); a stereo model takes left, right and optionally "
                              "context and hints")
        if d.output not in outputs:
            raise PluginError(f"onnx: {self.path}: output {d.output!r} is not in the graph (outputs: {list(outputs)})")
        channel_axis = 1 if d.layout == "NCHW" else 3
        for name in wanted:
            shape = inputs[name].shape
            if len(shape) != 4:
                raise PluginError(f"onnx: {self.path}: input {name!r} has shape {shape}; a stereo model takes "
                                  f"4-D {d.layout} images")
            if "float" not in inputs[name].type:
                raise PluginError(f"onnx: {self.path}: input {name!r} is {inputs[name].type}, expected a float tensor")
            dims = _dims(shape)
            channels = 1 if name == d.hints else d.channels
            if dims[channel_axis] is not None and dims[channel_axis] != channels:
                what = "a hints map has one channel" if name == d.hints else f"the description says color={d.color!r}"
                raise PluginError(f"onnx: {self.path}: input {name!r} has {dims[channel_axis]} channels "
                                  f"({d.layout} {shape}) but {what} ({channels} channel(s))")
            spatial = [dims[2], dims[3]] if d.layout == "NCHW" else [dims[1], dims[2]]
            if d.dynamic and any(v is not None for v in spatial):
                raise PluginError(f"onnx: {self.path}: input {name!r} has a fixed size {shape} but the "
                                  f"description says dynamic=true")
            if not d.dynamic and spatial not in ([d.height, d.width], [None, None]):
                raise PluginError(f"onnx: {self.path}: input {name!r} has size {shape}, the description "
                                  f"says {d.height}x{d.width}")
        batch = _dims(inputs[d.left].shape)[0]
        self._max_batch = batch if batch is not None else None
        # bytes (estimate) of the largest single-frame run so far: ONNX Runtime's arena keeps that
        # memory and reuses it, so it is not needed again (it no longer shows as available)
        self._held_bytes = 0
        out_rank = len(outputs[d.output].shape)
        if out_rank not in (2, 3, 4):
            raise PluginError(f"onnx: {self.path}: output {d.output!r} has shape {outputs[d.output].shape}; "
                              f"a disparity is (N, 1, H, W), (N, H, W) or (H, W)")

    def _self_check(self) -> None:
        """Run the model on synthetic pairs of known disparity; [`PluginError`][vpp4dc.errors.PluginError] when the result
        shows that the description is wrong (see [`diagnose_self_check`][vpp4dc_onnx.matcher.diagnose_self_check])."""
        d = self.description
        if d.dynamic:
            h, w = round_up(48, d.divisor), round_up(96, d.divisor)
        else:
            assert d.height is not None and d.width is not None
            h, w = d.height, d.width
        if h * w > SELF_CHECK_MAX_PIXELS:
            return  # a static model too large to check cheaply (docs/onnx.md)
        shift = SELF_CHECK_SHIFT if d.max_disparity is None else max(1, min(SELF_CHECK_SHIFT, int(d.max_disparity // 4)))

        def median(disparity: int, swap: bool = False) -> float:
            tex = np.random.default_rng(0).uniform(0, 255, (h, w + disparity)).astype(np.float32)
            left = np.repeat(tex[:, :w, None], 3, axis=2)  # left x sees what right shows at x - disparity
            right = np.repeat(tex[:, disparity:, None], 3, axis=2)
            mask = np.random.default_rng(1).random((h, w)) < 0.05
            hints = np.where(mask, np.float32(disparity), np.float32(np.nan)).astype(np.float32)
            a, b = (right, left) if swap else (left, right)
            (out,) = self._signed_batch([a], [b], [left] if d.context else None, [hints] if d.hints else None)
            centre = out[h // 8: h - h // 8, 2 * disparity + w // 8: w - w // 8]
            finite = centre[np.isfinite(centre)]
            return float(np.median(finite)) if finite.size >= 0.5 * centre.size else float("nan")

        problem = diagnose_self_check(shift, median)
        if problem:
            raise PluginError(
                f"onnx: {self.path.name} fails its self-check on {h}x{w} synthetic pairs of known disparity: "
                f"{problem}. Fix the model description (docs/onnx.md), or pass self_check=False to load it anyway")

    def memory_bytes(self, shape: tuple[int, int], batch: int = 1) -> int:
        """Estimated peak memory (bytes) of one run on ``batch`` frames of ``shape`` (H, W) px:
        `BYTES_PER_PIXEL` per padded pixel and frame (the runtime's tensors, measured on the
        shipped RAFT-Stereo small) plus the float32 inputs prepared here, twice."""
        th, tw = self._target_size(*shape) if self.description.dynamic else (
            max(shape[0], self.description.height or 0), max(shape[1], self.description.width or 0))
        pixels = th * tw * batch
        channels = sum(1 if n == self.description.hints else self.description.channels
                       for n in self.description.input_names)
        return pixels * (BYTES_PER_PIXEL + 2 * 4 * channels)

    @property
    def info(self) -> MatcherInfo:
        return self._info

    def __getstate__(self) -> dict[str, Any]:
        # an InferenceSession cannot be pickled: keep what re-creates it (for worker processes)
        return dict(self._init_args)

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(**state)  # type: ignore[misc]

    # ------------------------------------------------------------------ running
    def _target_size(self, h: int, w: int) -> tuple[int, int]:
        d = self.description
        if d.dynamic:
            return h + (-h) % d.divisor, w + (-w) % d.divisor
        assert d.height is not None and d.width is not None
        if h > d.height or w > d.width:
            raise InputError(f"onnx: {d.name} ({self.path.name}) is a static model of size {d.height}x{d.width} "
                             f"(H x W); the input is {h}x{w}: export it with --dynamic or at a larger size")
        return d.height, d.width

    def _prepare(self, image: NDArray[Any], size: tuple[int, int], what: str) -> NDArray[np.float32]:
        d = self.description
        arr: NDArray[Any] = np.asarray(image, dtype=np.float32)
        if arr.ndim == 2:
            arr = arr[:, :, None]
        if arr.ndim != 3 or arr.shape[2] not in (1, 3):
            raise InputError(f"onnx: {what} must be (H, W), (H, W, 1) or (H, W, 3), got shape {np.shape(image)}")
        if d.color == "grey":
            arr = luminance(arr)[:, :, None]  # BT.601, as the core's patterns
        else:
            arr = np.repeat(arr, 3, axis=2) if arr.shape[2] == 1 else arr
            if d.color == "bgr":
                arr = arr[:, :, ::-1]
        h, w = arr.shape[:2]
        th, tw = size
        ph, pw = th - h, tw - w
        if ph or pw:  # split evenly, as the torch matchers do
            pads = ((ph // 2, ph - ph // 2), (pw // 2, pw - pw // 2), (0, 0))
            arr = np.pad(arr, pads, mode="edge" if d.pad_mode == "replicate" else "constant")
        low, high = d.input_range
        arr = low + (high - low) * arr / 255.0
        arr = (arr - np.asarray(d.mean, np.float32)) / np.asarray(d.std, np.float32)
        if d.layout == "NCHW":
            arr = arr.transpose(2, 0, 1)
        return np.ascontiguousarray(arr, dtype=np.float32)

    def _prepare_hints(self, hints: NDArray[Any], size: tuple[int, int]) -> NDArray[np.float32]:
        """The ``(H, W)`` hints map (px, NaN or 0 = no hint) as the graph's hints input: filled as
        ``hints_init`` says (the same core interpolation the torch matcher uses), edge-padded."""
        from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation

        d = self.description
        arr = np.asarray(hints, dtype=np.float32)
        valid = np.isfinite(arr) & (arr > 0)
        raw = np.where(valid, arr, np.float32(0.0)).astype(np.float32)
        if d.hints_init is None:
            filled = raw
        elif not valid.any():
            filled = np.zeros(arr.shape, np.float32)
        else:
            interp = linear_interpolation if d.hints_init == "linear" else nearest_interpolation
            filled = np.asarray(interp(raw), dtype=np.float32)
        h, w = filled.shape
        ph, pw = size[0] - h, size[1] - w
        if ph or pw:  # split evenly, edge-replicated, as the torch matchers pad the hints
            filled = np.pad(filled, ((ph // 2, ph - ph // 2), (pw // 2, pw - pw // 2)), mode="edge")
        out = filled[None] if d.layout == "NCHW" else filled[:, :, None]
        return np.ascontiguousarray(out, dtype=np.float32)

    def compute(self, left: NDArray[np.float32], right: NDArray[np.float32], *,
                context: NDArray[np.float32] | None = None,
                hints: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
        """Disparity (H, W) float32 pixels of ``left`` (H, W[, C]) 0..255 against ``right``.

        ``context`` (H, W, 3) is fed to a graph with a context input, ``hints`` (H, W) px (NaN
        or 0 where none) to a graph with a hints input (``info.uses_hints``); otherwise ignored.
        """
        return self.compute_batch([left], [right], contexts=None if context is None else [context],
                                  hints=None if hints is None else [hints])[0]

    def compute_batch(self, lefts: Sequence[NDArray[np.float32]], rights: Sequence[NDArray[np.float32]],
                      contexts: Sequence[NDArray[np.float32]] | None = None, *,
                      hints: Sequence[NDArray[np.float32]] | None = None) -> list[NDArray[np.float32]]:
        """[`compute`][vpp4dc_onnx.matcher.ONNXMatcher.compute] for several frames of one size (one run when the graph's batch is dynamic).

        ``lefts``/``rights`` (and ``contexts``): ``N`` images ``(H, W[, C])`` of one shape;
        ``hints``: ``N`` ``(H, W)`` maps, fed to a graph with a hints input, else only checked
        for shape. Returns ``N`` ``(H, W)`` float32 maps.
        """
        out = self._signed_batch(lefts, rights, contexts, hints)
        for disp in out:
            disp[~(np.isfinite(disp) & (disp >= 0))] = np.nan
        return out

    def _signed_batch(self, lefts: Sequence[NDArray[np.float32]], rights: Sequence[NDArray[np.float32]],
                      contexts: Sequence[NDArray[np.float32]] | None,
                      hints: Sequence[NDArray[np.float32]] | None) -> list[NDArray[np.float32]]:
        """[`compute_batch`][vpp4dc_onnx.matcher.ONNXMatcher.compute_batch] before negative and non-finite values become NaN (sign kept)."""
        d = self.description
        h, w = check_batch("onnx", lefts, rights, contexts, hints)
        if d.context is not None and contexts is None:
            raise InputError(f"onnx: {d.name} reads the RGB context image (info.uses_context); pass context=")
        if d.hints is not None and (hints is None or len(hints) != len(lefts)):
            raise InputError(f"onnx: {d.name} reads the hints map of every frame (info.uses_hints); pass hints=")
        size = self._target_size(h, w)
        n = len(lefts)
        # frames run in chunks that fit the memory (a batch of big frames, e.g. an ensemble's
        # members, must not fail where its frames one by one would not)
        held = self._held_bytes
        step = self._max_batch if self._max_batch is not None else fitting_batch(
            lambda k: self.memory_bytes((h, w), k) - held, n)
        step = min(step, n)
        check_memory(self.memory_bytes((h, w), step),
                     f"onnx: {d.name} on {step} frame(s) of {h}x{w} (padded to {size[0]}x{size[1]})",
                     "downscale the frames or use a smaller model", held=held)
        outputs: list[NDArray[np.float32]] = []
        for start in range(0, n, step):
            chunk = range(start, min(n, start + step))
            batch = {d.left: np.stack([self._prepare(lefts[i], size, "left") for i in chunk]),
                     d.right: np.stack([self._prepare(rights[i], size, "right") for i in chunk])}
            if d.context is not None:
                assert contexts is not None
                batch[d.context] = np.stack([self._prepare(contexts[i], size, "context") for i in chunk])
            if d.hints is not None:
                assert hints is not None
                batch[d.hints] = np.stack([self._prepare_hints(hints[i], size) for i in chunk])
            try:
                (raw,) = self.session.run([d.output], batch, self._run_options(len(chunk)))
            except Exception as exc:  # onnxruntime's own error types
                first = str(exc).strip().splitlines()[0][:300]
                raise PluginError(f"onnx: running {self.path.name} on a batch of {size[0]}x{size[1]} failed: {first}") from None
            if len(chunk) == 1:  # multi-frame runs give their arena memory back (_run_options)
                self._held_bytes = max(self._held_bytes, self.memory_bytes((h, w), 1))
            outputs.extend(self._read_output(np.asarray(raw), len(chunk), size))
        ph, pw = size[0] - h, size[1] - w
        top, left_pad = ph // 2, pw // 2
        out = []
        for disp in outputs:
            out.append(np.array(disp[top: top + h, left_pad: left_pad + w], dtype=np.float32, order="C"))
        return out

    def _run_options(self, frames: int) -> Any:
        """``RunOptions`` of a run on ``frames`` frames: None (the defaults) for one frame, whose
        arena memory stays reserved for the next frame of the same size; for several (a chunk of a
        batch, e.g. an ensemble's members) the arena is shrunk back after the run, so that memory
        reserved for a batch is not kept (it would not be reused by single frames and would no
        longer show as available to the memory check of the next run)."""
        if frames <= 1:
            return None
        import onnxruntime as ort

        options = ort.RunOptions()
        options.add_run_config_entry("memory.enable_memory_arena_shrinkage", "cpu:0")
        return options

    def _read_output(self, raw: NDArray[Any], n: int, size: tuple[int, int]) -> list[NDArray[np.float32]]:
        d = self.description
        arr = raw
        if arr.ndim == 4 and arr.shape[1] == 1:
            arr = arr[:, 0]
        elif arr.ndim == 2 and n == 1:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[0] != n or tuple(arr.shape[1:]) != tuple(size):
            raise PluginError(f"onnx: {self.path.name} returned {d.output!r} of shape {raw.shape}; expected "
                              f"({n}, 1, {size[0]}, {size[1]}) for inputs of {size[0]}x{size[1]}")
        arr = arr.astype(np.float32) * np.float32(d.disparity_sign * d.disparity_scale)
        return list(arr)
