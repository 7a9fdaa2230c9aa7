"""Methods: one way from a method description to a frame's written outputs.

Every command goes through here: ``vpp4dc complete`` (one frame and ``--input-folder``),
``demo``, ``eval``, ``sweep`` and the executors' workers.

1. **Describe** a method: [`MethodSpec`][vpp4dc.completion.methods.MethodSpec], parsed from an ``eval --method`` string or
   JSON ([`MethodSpec.parse`][vpp4dc.completion.methods.MethodSpec.parse]) or from the pipeline flags of ``complete`` / ``demo``
   ([`method_from_flags`][vpp4dc.completion.methods.method_from_flags]). Without ``--matcher`` those commands (and ``eval`` without
   ``--method``) run [`default_method`][vpp4dc.completion.methods.default_method]: the shipped network through the fastest
   installed runtime, else VPP + SGM with a one-line note ([`choose_method`][vpp4dc.completion.methods.choose_method]).
2. **Build** its parts once: [`build_method`][vpp4dc.completion.methods.build_method] -> [`Method`][vpp4dc.completion.methods.Method] (the matcher, pattern,
   projector and fusion of a VPP method, or a registered baseline; learned weights are
   recorded by file name, size and sha256).
3. **Run** one frame: [`Method.pipeline`][vpp4dc.completion.methods.Method.pipeline] is the [`Pipeline`][vpp4dc.completion.pipeline.Pipeline]
   for the frame's intrinsics and baseline; [`Method.complete`][vpp4dc.completion.methods.Method.complete] / [`Method.run`][vpp4dc.completion.methods.Method.run]
   complete one frame (a sample: ``image``, ``sparse_depth``, ``intrinsics``, ``baseline``).
4. **Write** one frame's outputs as one set: [`output_paths`][vpp4dc.completion.methods.output_paths] and [`write_outputs`][vpp4dc.completion.methods.write_outputs]
   (KITTI uint16 PNG, float32 ``.npy`` in metres, a coloured preview written last).

```pycon
>>> spec = MethodSpec.parse("vpp:sgm:adaptive")
>>> spec.label, spec.kind, spec.name, spec.pattern
('vpp-sgm-adaptive', 'vpp', 'sgm', 'adaptive')
>>> MethodSpec.parse("nearest").kind
'baseline'
>>> file_safe("2011_09_26/frame 0005")
'2011_09_26_frame_0005'

```
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.errors import InputError
from vpp4dc.geometry.rig import DIRECTIONS, Direction
from vpp4dc.visualize import depth_preview

if TYPE_CHECKING:  # the parts are imported when a method is built
    from vpp4dc.completion.baselines import Baseline
    from vpp4dc.completion.fusion import Fusion
    from vpp4dc.completion.pipeline import Completion, Pipeline
    from vpp4dc.geometry.camera import Intrinsics
    from vpp4dc.matching.matcher import StereoMatcher
    from vpp4dc.projection.pattern import Pattern
    from vpp4dc.projection.projector import VirtualPatternProjector

__all__ = [
    "DEFAULT_RUNTIMES",
    "FALLBACK_METHOD",
    "SHIPPED_NETWORK",
    "Method",
    "MethodChoice",
    "MethodSpec",
    "NETWORK_PATTERN",
    "build_method",
    "choice_from_args",
    "choose_method",
    "default_method",
    "described_method",
    "file_safe",
    "finite_depth",
    "gpus_per_worker",
    "json_options",
    "method_from_args",
    "method_from_flags",
    "output_paths",
    "outputs_state",
    "remove_leftovers",
    "remove_outputs",
    "weights_record",
    "write_json",
    "write_outputs",
]

def file_safe(name: str) -> str:
    """``name`` with every run of characters other than ``A-Z a-z 0-9 . _ + -`` replaced by
    ``_`` (for file names of frames and methods; ``"frame"`` when nothing is left)."""
    return re.sub(r"[^A-Za-z0-9._+-]+", "_", name).strip("_") or "frame"


def write_json(path: Path, value: Any) -> Path:
    """Write ``value`` as indented JSON to ``path`` atomically (NaN allowed); return the path."""
    from vpp4dc.io import write_text

    return write_text(path, json.dumps(value, indent=2, allow_nan=True))


def json_options(text: str | None, what: str) -> dict[str, Any]:
    """The JSON object of a ``--WHAT-options`` flag (``{}`` for None or empty).

    Raises:
        InputError: not valid JSON, or not an object.
    """
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"--{what}-options: not valid JSON ({exc.msg}): {text!r}") from None
    if not isinstance(value, dict):
        raise InputError(f"--{what}-options: expected a JSON object like '{{\"key\": 1}}', got {text!r}")
    return value


@attrs.frozen
class MethodSpec:
    """One method: a matcher on virtual pairs, or a registered baseline.

    Attributes:
        label: unique name in tables and file names.
        kind: ``"vpp"`` (a matcher on virtual pairs) or ``"baseline"`` (a registered baseline).
        name: the matcher or baseline name.
        options: its options.
        pattern: pattern name (vpp only).
        pattern_options: pattern options (vpp only).
        baseline_m: virtual baseline in metres; None = the sample's suggestion (vpp only).
        seed: pattern seed (vpp only).
        projector_options: options of [`VirtualPatternProjector`][vpp4dc.projection.projector.VirtualPatternProjector]
            (e.g. ``{"pad": false}``; vpp only).
        fusion: options of [`Fusion`][vpp4dc.completion.fusion.Fusion] (e.g. ``{"radius": 2}``), or None for
            no fusion (vpp only).
        direction: where the virtual target camera sits: ``right`` (default), ``left``,
            ``below`` or ``above`` (vpp only).
        ensemble: test-time ensemble (vpp only): None (one run), a member count N, or
            ``{"size": N, "patch_sizes": [...], "baselines": [...]}``
            ([`Ensemble`][vpp4dc.completion.ensemble.Ensemble]); left out of the records when None.
    """

    label: str
    kind: str
    name: str
    options: dict[str, Any] = attrs.field(factory=dict)
    pattern: str = "random"
    pattern_options: dict[str, Any] = attrs.field(factory=dict)
    baseline_m: float | None = None
    seed: int = 0
    projector_options: dict[str, Any] = attrs.field(factory=dict)
    fusion: dict[str, Any] | None = None
    direction: str = "right"
    ensemble: int | dict[str, Any] | None = None

    def __attrs_post_init__(self) -> None:
        if self.kind not in ("vpp", "baseline"):
            raise InputError(f"method {self.label!r}: kind must be 'vpp' or 'baseline', got {self.kind!r}")
        if self.direction not in DIRECTIONS:
            raise InputError(f"method {self.label!r}: direction must be one of {', '.join(DIRECTIONS)}, "
                             f"got {self.direction!r}")
        if self.ensemble is not None:
            from vpp4dc.completion.ensemble import as_ensemble

            try:
                ens = as_ensemble(self.ensemble)
            except InputError as exc:
                raise InputError(f"method {self.label!r}: {exc}") from None
            if ens is not None and self.kind != "vpp":
                raise InputError(f"method {self.label!r}: ensemble applies to VPP methods, not the baseline {self.name!r}")
            object.__setattr__(self, "ensemble", None if ens is None else ens.as_json())

    @classmethod
    def parse(cls, text: str) -> MethodSpec:
        """From ``nearest`` / ``linear`` / ``ip_basic`` (baselines), ``vpp:MATCHER[:PATTERN]``,
        or a JSON object with the attributes above (``label`` optional; ``matcher`` may stand
        for ``name`` of a VPP method).

        Raises:
            InputError: none of these forms, or a JSON object with unknown keys.
        """
        text = text.strip()
        if text.startswith("{"):
            return cls._from_json(text)
        if text.startswith("vpp:"):
            parts = text.split(":")
            if len(parts) not in (2, 3) or not parts[1]:
                raise InputError(f"method {text!r}: expected vpp:MATCHER or vpp:MATCHER:PATTERN")
            pattern = parts[2] if len(parts) == 3 else "random"
            return cls(label=f"vpp-{parts[1]}-{pattern}", kind="vpp", name=parts[1], pattern=pattern)
        if not text or ":" in text:
            raise InputError(f"method {text!r}: expected a baseline name, vpp:MATCHER[:PATTERN] or JSON")
        return cls(label=text, kind="baseline", name=text)

    @classmethod
    def _from_json(cls, text: str) -> MethodSpec:
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"method {text!r}: not valid JSON ({exc.msg})") from None
        if not isinstance(d, dict) or not ("name" in d or "matcher" in d):
            raise InputError(f"method {text!r}: a JSON method needs a 'matcher' (VPP) or a 'name' (baseline)")
        d.setdefault("kind", "vpp" if "pattern" in d or "matcher" in d else "baseline")
        if "matcher" in d:
            d["name"] = d.pop("matcher")
        d.setdefault("label", d["name"] if d["kind"] == "baseline" else f"vpp-{d['name']}-{d.get('pattern', 'random')}"
                     + (f"-ens{d['ensemble']}" if isinstance(d.get("ensemble"), int) and d["ensemble"] > 1 else ""))
        unknown = set(d) - {f.name for f in attrs.fields(cls)}
        if unknown:
            raise InputError(f"method {text!r}: unknown keys {sorted(unknown)}")
        return cls(**d)

    def as_dict(self) -> dict[str, Any]:
        """The attributes as a dict (what ``run.json`` stores; ``ensemble`` only when set, so
        records made before it existed still match)."""
        return attrs.asdict(self, filter=lambda a, v: not (a.name == "ensemble" and v is None))

    def as_json(self) -> dict[str, Any]:
        """The attributes after a JSON round trip (tuples become lists): what records store as ``spec``."""
        return json.loads(json.dumps(self.as_dict(), sort_keys=True, default=str))


def method_from_flags(
    *,
    matcher: str = "sgm",
    matcher_options: str | Mapping[str, Any] | None = None,
    weights: str | None = None,
    model: str | None = None,
    pattern: str = "random",
    pattern_options: str | Mapping[str, Any] | None = None,
    baseline: float | None = None,
    direction: str = "right",
    fill: float = 0.0,
    no_padding: bool = False,
    seed: int = 0,
    fusion: str | None = None,
    fusion_radius: float = float("inf"),
    ensemble: int | None = None,
    label: str = "complete",
) -> MethodSpec:
    """The VPP method of the pipeline flags of ``complete`` and ``demo`` (same names, same
    meaning: see ``docs/cli.md``); ``matcher_options`` / ``pattern_options`` are JSON text
    or dicts, ``weights`` / ``model`` fill the matcher options of those names, ``baseline``
    is in metres (None = each frame's suggestion).

    Raises:
        InputError: options that are not a JSON object, an unknown ``direction``, or a
            ``fusion_radius`` without ``fusion``.
    """
    options = dict(matcher_options) if isinstance(matcher_options, Mapping) else json_options(matcher_options, "matcher")
    if weights:
        options["weights"] = weights
    if model:
        options["model"] = model
    popts = dict(pattern_options) if isinstance(pattern_options, Mapping) else json_options(pattern_options, "pattern")
    if fusion is None and fusion_radius != float("inf"):  # a radius alone would silently do nothing
        raise InputError(f"--fusion-radius {fusion_radius:g} applies with --fusion (linear or nearest); give --fusion too")
    return MethodSpec(label=label, kind="vpp", name=matcher, options=options, pattern=pattern,
                      pattern_options=popts, baseline_m=baseline, seed=seed,
                      projector_options={"fill": fill, "pad": not no_padding},
                      fusion={"method": fusion, "radius": fusion_radius} if fusion else None, direction=direction,
                      ensemble=ensemble)


#: The pipeline flags of ``complete`` and ``demo`` (the keywords of :func:`method_from_flags`).
PIPELINE_FLAGS: tuple[str, ...] = ("matcher", "matcher_options", "weights", "model", "pattern", "pattern_options",
                                   "baseline", "direction", "fill", "no_padding", "seed", "fusion", "fusion_radius",
                                   "ensemble")


#: The tag of the shipped network (RAFT-Stereo small trained for virtual patterns; see
#: ``docs/training.md``): ``vpp4dc-onnx`` resolves it as ``model=``, ``vpp4dc-torch`` as ``weights=``.
SHIPPED_NETWORK = "vpp-synth"

#: The runtimes of the shipped network, fastest first (ONNX Runtime ran its graph about 2x
#: faster than torch on a KITTI frame, and needs no torch): ``(runtime, matcher, options)``.
DEFAULT_RUNTIMES: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("onnx", "onnx", {"model": SHIPPED_NETWORK}),
    ("torch", "raft-stereo", {"weights": SHIPPED_NETWORK}),
)

#: The pattern the shipped network was evaluated with (docs/training.md: "the adaptive
#: pattern for the network").
NETWORK_PATTERN = "adaptive"

#: The default VPP method when no runtime of the network is installed (SGM is in the core).
FALLBACK_METHOD = "vpp:sgm:random"


@attrs.frozen
class MethodChoice:
    """What [`default_method`][vpp4dc.completion.methods.default_method] / [`choose_method`][vpp4dc.completion.methods.choose_method] picked, and why.

    Attributes:
        spec: the method.
        reason: one line on why this method (for summaries and logs).
        runtime: ``"onnx"`` or ``"torch"`` when the default picked the shipped network, else
            None (an explicit ``--matcher``, or the SGM fallback).
        note: one line the command prints on standard error (the SGM fallback and what to
            install, or a deprecated flag), else None.
        matcher: the matcher built while probing the runtime, handed to
            [`build_method`][vpp4dc.completion.methods.build_method] so it is not built twice (None when nothing was built).
    """

    spec: MethodSpec
    reason: str
    runtime: str | None = None
    note: str | None = None
    matcher: StereoMatcher | None = attrs.field(default=None, eq=False, repr=False)

    def announce(self, stream: Any = None) -> MethodChoice:
        """Print `note` (when there is one) as one line on ``stream`` (default: standard
        error); return self."""
        if self.note:
            import sys

            print(self.note, file=stream if stream is not None else sys.stderr)
        return self


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:160]}" if text else type(exc).__name__


def default_method(label: str | None = None) -> MethodChoice:
    """The best shipped configuration per the project's evaluation table (docs/training.md):
    VPP + the shipped network `SHIPPED_NETWORK` with the adaptive pattern, through the
    first runtime of `DEFAULT_RUNTIMES` whose matcher builds (ONNX Runtime, then torch);
    else `FALLBACK_METHOD` (VPP + SGM, random pattern) with a one-line ``note`` naming
    what to install. ``label`` defaults to ``vpp-synth-onnx`` / ``vpp-synth-torch`` /
    ``vpp-sgm-random`` (distinct per runtime, so ``eval`` never reuses another runtime's records).
    Probing builds the matcher (returned as `MethodChoice.matcher`)."""
    from vpp4dc.errors import UnknownNameError
    from vpp4dc.matching.registry import create_matcher

    failed: list[str] = []
    for runtime, name, options in DEFAULT_RUNTIMES:
        try:
            matcher = create_matcher(name, **options)
        except UnknownNameError:
            failed.append(f"{name}: not installed")
            continue
        except Exception as exc:  # installed but unusable (no shipped file yet, damaged, no torch): next one
            failed.append(f"{name}: {_first_line(exc)}")
            continue
        spec = MethodSpec(label=label or f"{SHIPPED_NETWORK}-{runtime}", kind="vpp", name=name,
                          options=dict(options), pattern=NETWORK_PATTERN)
        through = {"onnx": "ONNX Runtime"}.get(runtime, runtime)
        broken = [f for f in failed if not f.endswith(": not installed")]  # a faster runtime that failed
        note = (f"vpp4dc: note: running {SHIPPED_NETWORK} through {through}; a faster runtime is installed "
                f"but failed ({'; '.join(broken)})") if broken else None
        return MethodChoice(spec, reason=f"default: the shipped network {SHIPPED_NETWORK} through {through}",
                            runtime=runtime, note=note, matcher=matcher)
    spec = MethodSpec.parse(FALLBACK_METHOD)
    if label:
        spec = attrs.evolve(spec, label=label)
    note = (f"vpp4dc: note: using VPP + SGM; the shipped network {SHIPPED_NETWORK} (more accurate than SGM) needs "
            f"`pip install vpp4dc-onnx` (light, no torch) or vpp4dc-torch ({'; '.join(failed)})")
    return MethodChoice(spec, reason=f"default: VPP + SGM, no runtime of {SHIPPED_NETWORK} installed",
                        note=note)


#: The pipeline flags' values when not given (a flag that differs conflicts with ``--method``).
FLAG_DEFAULTS: dict[str, Any] = {"matcher": None, "matcher_options": None, "weights": None, "model": None,
                                 "pattern": None, "pattern_options": None, "direction": "right", "fill": 0.0,
                                 "no_padding": False, "seed": 0, "fusion": None, "fusion_radius": float("inf")}


def described_method(text: str, flags: Mapping[str, Any] | None = None) -> MethodChoice:
    """The method of ``complete --method TEXT``: the same descriptions as ``eval --method``
    ([`MethodSpec.parse`][vpp4dc.completion.methods.MethodSpec.parse]: ``nearest``, ``linear``, ``ip_basic``,
    ``vpp:MATCHER[:PATTERN]`` or a JSON object). ``flags`` are the other pipeline flags
    (`PIPELINE_FLAGS`): the description is the whole method, so a flag given beside it is
    refused, except ``baseline`` (metres), which sets a VPP method's ``baseline_m`` when the
    description has none.

    Raises:
        InputError: not a method description, a pipeline flag beside it, or ``baseline`` with a
            baseline method (it has no virtual camera).
    """
    spec = MethodSpec.parse(text)
    given = dict(flags or {})
    clash = []
    for key, default in FLAG_DEFAULTS.items():
        value = given.get(key, default)
        if (bool(value) if default is None else value != default):
            clash.append(f"--{key.replace('_', '-')}")
    if clash:
        raise InputError(f"--method {text!r} describes the whole method; drop {', '.join(clash)} "
                         "(or put them in a JSON --method, e.g. '{\"matcher\": \"sgm\", \"pattern\": \"adaptive\"}')")
    baseline = given.get("baseline")
    if baseline is not None:
        if spec.kind == "baseline":
            raise InputError(f"--baseline applies to VPP methods; --method {spec.name!r} is an interpolation "
                             "baseline without a virtual camera: drop --baseline")
        if spec.baseline_m is None:
            spec = attrs.evolve(spec, baseline_m=float(baseline))
    return MethodChoice(spec, reason=f"--method {text}")


def choose_method(flags: Mapping[str, Any], *, label: str = "complete") -> MethodChoice:
    """The method of the pipeline flags of ``complete`` / ``demo`` (the keywords of
    [`method_from_flags`][vpp4dc.completion.methods.method_from_flags]; ``matcher`` / ``pattern`` None or missing = not given).

    An explicit ``matcher`` always wins (its pattern defaults to ``random``). Without one:
    ``matcher_options`` alone keeps meaning SGM options, as before the network was the
    default (with a note to give ``--matcher sgm``); ``weights`` / ``model`` need a matcher;
    otherwise [`default_method`][vpp4dc.completion.methods.default_method] picks the method, and the other flags (pattern, baseline,
    direction, fill, padding, seed, fusion) apply to it.

    A ``method`` entry (``complete --method``) describes the whole method instead
    ([`described_method`][vpp4dc.completion.methods.described_method]).

    Raises:
        InputError: ``weights`` / ``model`` without ``matcher``, or bad flags (see
            [`method_from_flags`][vpp4dc.completion.methods.method_from_flags]).
    """
    given = {k: v for k, v in flags.items() if k in PIPELINE_FLAGS}
    if flags.get("method"):
        text = flags["method"]
        if not isinstance(text, str):  # eval's repeatable --method is a list
            if len(text) != 1:
                raise InputError(f"--method: complete runs one method, got {len(text)}")
            text = text[0]
        return described_method(text, given)
    if given.get("matcher"):
        return MethodChoice(method_from_flags(label=label, **{**given, "pattern": given.get("pattern") or "random"}),
                            reason=f"--matcher {given['matcher']}")
    for key in ("weights", "model"):
        if given.get(key):
            raise InputError(f"--{key} needs --matcher (e.g. --matcher raft-stereo --weights {SHIPPED_NETWORK}, "
                             f"--matcher onnx --model FILE.onnx); without --matcher the default method runs")
    if given.get("matcher_options"):
        spec = method_from_flags(label=label, **{**given, "matcher": "sgm", "pattern": given.get("pattern") or "random"})
        return MethodChoice(spec, reason="--matcher-options without --matcher: sgm",
                            note="vpp4dc: note: --matcher-options without --matcher configures sgm, as before the "
                                 "shipped network became the default; give --matcher sgm")
    method_from_flags(label=label, **{**given, "matcher": "sgm", "pattern": "random"})  # flag errors before the probe
    choice = default_method(label)
    spec = method_from_flags(label=label, **{**given, "matcher": choice.spec.name,
                                             "matcher_options": choice.spec.options,
                                             "pattern": given.get("pattern") or choice.spec.pattern})
    return attrs.evolve(choice, spec=spec)


def choice_from_args(args: Any, *, label: str = "complete") -> MethodChoice:
    """[`choose_method`][vpp4dc.completion.methods.choose_method] of the pipeline flags in parsed arguments (an
    ``argparse.Namespace``; the attributes of `PIPELINE_FLAGS` that it has)."""
    return choose_method(vars(args), label=label)


def method_from_args(args: Any, *, label: str = "complete") -> MethodSpec:
    """The spec of [`choice_from_args`][vpp4dc.completion.methods.choice_from_args] (explicit flags, else the default method)."""
    return choice_from_args(args, label=label).spec


def gpus_per_worker(methods: Sequence[MethodSpec]) -> float:
    """GPUs a worker of these methods needs: 1 when a method runs its matcher on CUDA
    (``"device": "cuda..."``), else 0."""
    for m in methods:
        device = str(m.options.get("device", "")) if m.kind == "vpp" else ""
        if device.startswith("cuda"):
            return 1.0
    return 0.0


def weights_record(path: Any) -> dict[str, Any] | None:
    """``{"file", "bytes", "sha256"}`` of a learned matcher's weights file (recorded with its
    results), ``{"file", "missing": True}`` when there is no such file, None for no weights."""
    if not path:
        return None
    from vpp4dc.io import file_sha256

    p = Path(str(path))
    if not p.is_file():
        return {"file": p.name, "missing": True}
    return {"file": p.name, "bytes": p.stat().st_size, "sha256": file_sha256(p)}


class Method:
    """A [`MethodSpec`][vpp4dc.completion.methods.MethodSpec] with its parts built once (build it with [`build_method`][vpp4dc.completion.methods.build_method]).

    Attributes:
        spec: the description.
        weights: the record of the matcher's weights or model file (see [`weights_record`][vpp4dc.completion.methods.weights_record];
            a shipped name is recorded with the file behind it), or None.
        matcher, pattern, projector, fusion: the parts of a VPP method (None for a baseline).
        baseline: the completer of a baseline method (None for VPP).
    """

    def __init__(self, spec: MethodSpec, matcher: StereoMatcher | None = None) -> None:
        from vpp4dc.completion.fusion import Fusion
        from vpp4dc.matching.registry import create_baseline, create_matcher, create_pattern
        from vpp4dc.projection.projector import VirtualPatternProjector

        self.spec = spec
        learned = spec.options.get("weights") or spec.options.get("model")
        self.weights = weights_record(learned)
        self.matcher: StereoMatcher | None = None
        self.pattern: Pattern | None = None
        self.projector: VirtualPatternProjector | None = None
        self.fusion: Fusion | None = None
        self.baseline: Baseline | None = None
        if spec.kind == "baseline":
            self.baseline = create_baseline(spec.name, **spec.options)
            return
        self.matcher = matcher if matcher is not None else create_matcher(spec.name, **spec.options)
        # a shipped name -> the file behind it (torch: weights_file; onnx: the model's path)
        resolved = getattr(self.matcher, "weights_file", None) or getattr(self.matcher, "path", None)
        if resolved is not None and self.weights is not None and self.weights.get("missing"):
            self.weights = {"name": str(learned), **(weights_record(resolved) or {})}
        self.pattern = create_pattern(spec.pattern, **spec.pattern_options)
        self.projector = VirtualPatternProjector(**spec.projector_options)
        self.fusion = Fusion(**spec.fusion) if spec.fusion is not None else None

    def pipeline(self, intrinsics: Intrinsics, baseline: float | None = None) -> Pipeline:
        """The [`Pipeline`][vpp4dc.completion.pipeline.Pipeline] of a VPP method for a frame's
        [`Intrinsics`][vpp4dc.geometry.camera.Intrinsics] and virtual ``baseline`` in metres
        (the spec's ``baseline_m`` wins over it when set).

        Raises:
            InputError: a baseline method, or no baseline at all.
        """
        if self.matcher is None or self.pattern is None or self.projector is None:
            raise InputError(f"method {self.spec.label!r} is the baseline {self.spec.name!r}: it has no pipeline")
        b = self.spec.baseline_m if self.spec.baseline_m is not None else baseline
        if b is None:
            raise InputError(f"method {self.spec.label!r}: no virtual baseline (give baseline_m or --baseline)")
        from vpp4dc.completion.pipeline import Pipeline
        from vpp4dc.geometry.rig import VirtualRig

        return Pipeline(rig=VirtualRig(intrinsics, baseline=b, direction=cast(Direction, self.spec.direction)),
                        matcher=self.matcher, pattern=self.pattern, projector=self.projector,
                        seed=self.spec.seed, fusion=self.fusion, ensemble=self.spec.ensemble)

    def complete(self, image: Any, sparse_depth: Any, intrinsics: Intrinsics | None = None,
                 baseline: float | None = None) -> tuple[NDArray[np.float32], Completion | None]:
        """Complete one frame: ``image`` ``(H, W, 3)``, ``sparse_depth`` ``(H, W)`` metres
        (0 = none), the frame's intrinsics and suggested baseline (m; VPP only).

        Returns:
            ``(depth, completion)``: ``(H, W)`` float32 dense depth in metres (0 or NaN =
            no estimate) and, for VPP, the [`Completion`][vpp4dc.completion.pipeline.Completion]
            (None for a baseline).
        """
        if self.baseline is not None:
            return self.baseline.complete(image, sparse_depth), None
        if intrinsics is None:
            raise InputError(f"method {self.spec.label!r}: VPP needs the frame's intrinsics")
        out = self.pipeline(intrinsics, baseline).complete(image, sparse_depth)
        return out.depth, out

    def run(self, sample: Any) -> tuple[NDArray[np.float32], Completion | None]:
        """[`complete`][vpp4dc.completion.methods.Method.complete] on a sample (``image``, ``sparse_depth``, ``intrinsics``, ``baseline``)."""
        return self.complete(sample.image, sample.sparse_depth, sample.intrinsics, sample.baseline)

    def run_batch(self, samples: Sequence[Any]) -> list[tuple[NDArray[np.float32], Completion | None]]:
        """[`run`][vpp4dc.completion.methods.Method.run] on each sample, in order. VPP samples that share a rig (intrinsics and
        baseline) go through one [`complete_batch`][vpp4dc.completion.pipeline.Pipeline.complete_batch]
        call, so a matcher with ``compute_batch`` sees the frames of one size at once; the
        results equal ``[run(s) for s in samples]`` up to the matcher's batch-vs-single
        agreement (0.01 px, checked by the conformance kit)."""
        if self.spec.kind == "baseline" or len(samples) < 2:
            return [self.run(s) for s in samples]
        groups: dict[tuple[Any, float | None], list[int]] = {}
        for i, s in enumerate(samples):
            b = self.spec.baseline_m if self.spec.baseline_m is not None else s.baseline
            groups.setdefault((s.intrinsics, b), []).append(i)
        results: dict[int, tuple[NDArray[np.float32], Completion | None]] = {}
        for (intrinsics, b), indices in groups.items():
            pipe = self.pipeline(intrinsics, b)
            outs = pipe.complete_batch([samples[i].image for i in indices], [samples[i].sparse_depth for i in indices])
            results.update({i: (out.depth, out) for i, out in zip(indices, outs)})
        return [results[i] for i in range(len(samples))]


def build_method(spec: MethodSpec | str, matcher: StereoMatcher | None = None) -> Method:
    """Build a method's parts once (a spec, or the text [`MethodSpec.parse`][vpp4dc.completion.methods.MethodSpec.parse] reads);
    ``matcher``: the spec's matcher when already built (e.g. `MethodChoice.matcher`).

    Raises:
        UnknownNameError: no matcher, pattern or baseline of that name is registered.
        InputError: bad options.
    """
    return Method(MethodSpec.parse(spec) if isinstance(spec, str) else spec, matcher)


#: The files of one completed frame, in the order they are written (the preview last:
#: all three present mean the frame is complete).
OUTPUT_ROLES: tuple[str, ...] = ("png", "npy", "preview")


def output_paths(out: Path, stem: str) -> dict[str, Path]:
    """The outputs of one frame named ``stem`` in folder ``out``: ``png``
    (``<stem>_depth.png``, KITTI uint16), ``npy`` (``<stem>_depth.npy``, float32 m) and
    ``preview`` (``<stem>_depth_color.png``). ``stem`` is used as given (see [`file_safe`][vpp4dc.completion.methods.file_safe])."""
    return {
        "png": out / f"{stem}_depth.png",
        "npy": out / f"{stem}_depth.npy",
        "preview": out / f"{stem}_depth_color.png",
    }


def finite_depth(depth: Any) -> NDArray[np.float32]:
    """``(H, W)`` float32 depth in metres with NaN and ±inf (no estimate) as 0, the files' convention."""
    return np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)


def write_outputs(paths: Mapping[str, Path], depth: Any) -> dict[str, str]:
    """Write one frame's depth (``(H, W)`` metres, NaN / inf / 0 = none) to the roles of
    ``paths`` that are present, as **one set**: ``png`` (KITTI uint16, m × 256, capped at
    255 m), ``npy`` (float32 m) and ``preview`` (a coloured PNG with a colour bar below that states
    its range: [`depth_preview`][vpp4dc.visualize.depth_preview]) are all encoded and written to
    temporaries first, then renamed onto the targets in the order of `OUTPUT_ROLES`, the
    preview last ([`vpp4dc.io.write_files_atomically`][vpp4dc.io.write_files_atomically]): a failure (a full disk) leaves the
    old set whole and no partial new one; a process killed between two renames leaves the
    preview missing and its temporary beside it (see [`outputs_state`][vpp4dc.completion.methods.outputs_state]). Returns
    ``{role: path}`` as strings.

    Raises:
        InputError: an unknown role.
        OutputError: a file cannot be written (nothing of the set was replaced).
    """
    from vpp4dc.io import depth_file_bytes, image_file_bytes, write_files_atomically

    unknown = set(paths) - set(OUTPUT_ROLES)
    if unknown:
        raise InputError(f"write_outputs: unknown roles {sorted(unknown)}; expected some of {OUTPUT_ROLES}")
    d = finite_depth(depth)
    encoders = {
        "png": lambda p: depth_file_bytes(p, np.minimum(d, 255.0), format="kitti"),
        "npy": lambda p: depth_file_bytes(p, d, format="npy"),
        "preview": lambda p: image_file_bytes(p, depth_preview(d)[0]),
    }
    roles = [k for k in OUTPUT_ROLES if k in paths]
    write_files_atomically([(paths[k], encoders[k](paths[k])) for k in roles])
    return {k: str(paths[k]) for k in roles}


def outputs_state(paths: Mapping[str, Path]) -> str:
    """Where one frame's outputs ([`output_paths`][vpp4dc.completion.methods.output_paths]) stand on disk:

    * ``"complete"``: every file exists and no write of them was interrupted (the set is whole);
    * ``"interrupted"``: a [`write_outputs`][vpp4dc.completion.methods.write_outputs] was killed mid-way (its temporaries are
      still there): whatever exists is vpp4dc's, safe to recompute;
    * ``"partial"``: some files exist, with no sign of an interrupted write (maybe not vpp4dc's);
    * ``"absent"``: none exists.
    """
    from vpp4dc.io import leftover_temporaries

    if any(leftover_temporaries(p) for p in paths.values()):
        return "interrupted"
    present = [p.is_file() for p in paths.values()]
    return "complete" if all(present) else "partial" if any(present) else "absent"


def remove_leftovers(paths: Mapping[str, Path]) -> list[Path]:
    """Delete the temporaries an interrupted [`write_outputs`][vpp4dc.completion.methods.write_outputs] left beside ``paths``
    (only those of these files); return them."""
    from vpp4dc.io import leftover_temporaries

    removed = [t for p in paths.values() for t in leftover_temporaries(p)]
    for t in removed:
        t.unlink(missing_ok=True)
    return removed


def remove_outputs(paths: Mapping[str, Path]) -> None:
    """Delete one frame's outputs, the last role (the preview, whose presence means the set
    is complete) first, so a failure part-way leaves a set that reads as incomplete."""
    for role in reversed(OUTPUT_ROLES):
        if role in paths:
            paths[role].unlink(missing_ok=True)
