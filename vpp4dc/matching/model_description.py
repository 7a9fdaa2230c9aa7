"""The description of an exported stereo model: what a runtime needs to feed it and read it.

A stereo network exported to a graph format (ONNX) loses everything its Python wrapper knew:
which input is the left view, the layout and value range it expects, whether it reads a
context image, the sign and scale of its output and the multiple its sizes must have. A
[`ModelDescription`][vpp4dc.matching.model_description.ModelDescription] says all of that in a small JSON document stored beside the model
(``model.onnx`` -> ``model.json``) or in the model's metadata under the key ``"vpp4dc"``.

``vpp4dc export`` writes one for every model it exports; for a third-party model write it by
hand (see ``docs/onnx.md``). Pure Python (attrs + json): no runtime is imported here.

The value pipeline for each input image (vpp4dc's images are ``(H, W, C)`` float 0..255, RGB):

```text
x = image converted to ``color`` (rgb / bgr / grey)
x = low + (high - low) * x / 255          # input_range = (low, high)
x = (x - mean[c]) / std[c]                # per channel
x -> ``layout`` (NCHW or NHWC), float32
```

and the output: ``disparity_px = disparity_sign * disparity_scale * output``, left-referenced,
at the input resolution.

A model that reads the sparse hints (``hints`` names its input) takes them as the hints'
virtual disparity map ``(N, 1, H, W)`` float32 pixels, in the same layout position as the
images (NCHW: ``(N, 1, H, W)``; NHWC: ``(N, H, W, 1)``). The runtime first fills it as
``hints_init`` says: ``"nearest"`` / ``"linear"`` interpolate the valid hints (finite and
> 0) over the whole frame with [`vpp4dc.completion.baselines.nearest_interpolation`][vpp4dc.completion.baselines.nearest_interpolation] /
``linear_interpolation`` (all zeros when there is no hint), None feeds the raw map with 0
where there is no hint. The map is padded with edge replication (whatever ``pad_mode`` says
for the images) and never normalised.
"""

from __future__ import annotations

import json
import math
import numbers
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import attrs

from vpp4dc.errors import DataFileError, InputError, MissingFileError

#: The ``format`` string of the current schema.
FORMAT = "vpp4dc-stereo-model/1"
#: Metadata key under which the JSON description is stored inside a model file.
METADATA_KEY = "vpp4dc"

_LAYOUTS = ("NCHW", "NHWC")
_COLORS = ("rgb", "bgr", "grey")
_PADS = ("replicate", "zeros")
_HINTS_INIT = ("nearest", "linear")
#: Largest ``divisor`` a description may give (networks use 8..128).
MAX_DIVISOR = 1024
#: Largest fixed ``height`` / ``width`` (px) of a static model, and largest ``max_disparity`` (px).
MAX_SIDE = 16384
#: Bounds on the normalised images: every value within +-MAX_NORMALISED, and the 0..255 pixel
#: range spanning at least MIN_SPAN after ``input_range``/``mean``/``std`` (else the images
#: reach the graph as huge numbers or as a constant).
MAX_NORMALISED = 1e4
MIN_SPAN = 1e-3
#: Bounds on ``disparity_scale`` (pixels per output unit).
SCALE_RANGE = (1e-4, 1e4)
#: Longest description text parsed (bytes): a description is a few hundred bytes.
MAX_TEXT = 1_000_000


def _name(inst: Any, attribute: attrs.Attribute, value: Any) -> None:  # type: ignore[type-arg]
    if not isinstance(value, str) or not value.strip() or len(value) > 256:
        raise InputError(f"model description: {attribute.name} must be a non-empty name (a string of at most "
                         f"256 characters), got {value!r}")


def _optional_name(inst: Any, attribute: attrs.Attribute, value: Any) -> None:  # type: ignore[type-arg]
    if value is not None:
        _name(inst, attribute, value)


def _text(inst: Any, attribute: attrs.Attribute, value: Any) -> None:  # type: ignore[type-arg]
    if not isinstance(value, str):
        raise InputError(f"model description: {attribute.name} must be a string, got {type(value).__name__}")


def _bool(inst: Any, attribute: attrs.Attribute, value: Any) -> None:  # type: ignore[type-arg]
    if not isinstance(value, bool):
        raise InputError(f"model description: {attribute.name} must be true or false, got {value!r}")


def _in(choices: Sequence[str]) -> Any:
    def check(inst: Any, attribute: attrs.Attribute, value: Any) -> None:  # type: ignore[type-arg]
        if value not in choices:
            raise InputError(f"model description: {attribute.name} must be one of {list(choices)}, got {value!r}")
    return check


def _hints_init(inst: Any, attribute: attrs.Attribute, value: Any) -> None:  # type: ignore[type-arg]
    if value is not None and value not in _HINTS_INIT:
        raise InputError(f"model description: hints_init must be one of {list(_HINTS_INIT)} or null, got {value!r}")


def _divisor(inst: Any, attribute: attrs.Attribute, value: Any) -> None:  # type: ignore[type-arg]
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_DIVISOR:
        raise InputError(f"model description: {attribute.name} must be an integer >= 1 and <= {MAX_DIVISOR}, "
                         f"got {value!r}")


def _finite(values: Sequence[float], name: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"model description: {name} must be finite numbers, got {list(values)}")


def _one_or_three(value: Any, name: str) -> tuple[float, ...]:
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return (float(value),)
    if isinstance(value, (str, bytes, bool, Mapping)):
        raise InputError(f"model description: {name} must be a number or a list of numbers, got {value!r}")
    try:
        out = tuple(_number(v) for v in value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"model description: {name} must be a number or a list of numbers, got {value!r}") from None
    if len(out) not in (1, 3):
        raise InputError(f"model description: {name} must have 1 or 3 values, got {len(out)}")
    return out


def _mean(value: Any) -> tuple[float, ...]:
    return _one_or_three(value, "mean")


def _std(value: Any) -> tuple[float, ...]:
    return _one_or_three(value, "std")


def _number(value: Any) -> float:
    """``float(value)`` for a real number only (not a string, a bool or a list)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{value!r} is not a number")
    return float(value)


def _as_float(value: Any) -> Any:
    """A real number (numpy's included) as a Python float; anything else unchanged (then refused)."""
    return float(value) if isinstance(value, numbers.Real) and not isinstance(value, bool) else value


def _float_pair(value: Any) -> tuple[float, ...]:
    try:
        if isinstance(value, (str, bytes, Mapping)):
            raise TypeError("not a pair")
        return tuple(_number(x) for x in value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"model description: input_range must be two numbers, got {value!r}") from None


@attrs.frozen(kw_only=True)
class ModelDescription:
    """How to run an exported stereo model.

    Attributes:
        name: a name for people and logs, e.g. ``"raft-stereo-default"``.
        left: graph input name of the left (reference) view.
        right: graph input name of the right view.
        context: graph input name of the real RGB context image, or None if the model has none.
        hints: graph input name of the hints' virtual disparity map (pixels, see the module
            docstring), or None if the model does not read the hints.
        hints_init: how the runtime fills the hints map before feeding it: ``"nearest"`` or
            ``"linear"`` interpolation of the valid hints, or None (the raw map, 0 = no hint).
            Only with ``hints``.
        output: graph output name of the disparity; its shape is ``(N, 1, H, W)``, ``(N, H, W)``
            or ``(H, W)`` (N = 1).
        layout: ``"NCHW"`` or ``"NHWC"`` of every image input.
        color: ``"rgb"``, ``"bgr"`` or ``"grey"`` (one channel) for every image input.
        input_range: ``(low, high)`` the 0..255 images are mapped to before mean/std.
        mean: per-channel (or one) value subtracted after ``input_range``.
        std: per-channel (or one) divisor after ``mean``.
        disparity_sign: +1 if the output is the usual positive disparity, -1 for
            flow-style outputs (``x_right - x_left``).
        disparity_scale: pixels per output unit (e.g. 1/16 for fixed-point outputs, or the
            ratio of input to output width when the model returns a low-resolution map).
        divisor: height and width must be multiples of this (the runtime pads, then crops).
        dynamic: the model accepts any size that is a multiple of ``divisor``; otherwise only
            ``height`` x ``width`` (smaller inputs are padded up to it).
        height: the fixed input height (required when not dynamic; informative otherwise).
        width: the fixed input width, likewise.
        pad_mode: ``"replicate"`` or ``"zeros"``: how the runtime pads to the divisor / size.
        max_disparity: largest disparity the model can return (pixels), or None.
        source: free text: what the model was exported from (network, weights sha256, iters).
    """

    name: str = attrs.field(default="stereo-model", validator=_name)
    left: str = attrs.field(default="left", validator=_name)
    right: str = attrs.field(default="right", validator=_name)
    context: str | None = attrs.field(default=None, validator=_optional_name)
    hints: str | None = attrs.field(default=None, validator=_optional_name)
    hints_init: str | None = attrs.field(default=None, validator=_hints_init)
    output: str = attrs.field(default="disparity", validator=_name)
    layout: str = attrs.field(default="NCHW", validator=_in(_LAYOUTS))
    color: str = attrs.field(default="rgb", validator=_in(_COLORS))
    input_range: tuple[float, float] = attrs.field(default=(0.0, 255.0), converter=_float_pair)
    mean: tuple[float, ...] = attrs.field(default=(0.0,), converter=_mean)
    std: tuple[float, ...] = attrs.field(default=(1.0,), converter=_std)
    disparity_sign: int = 1
    disparity_scale: float = attrs.field(default=1.0, converter=_as_float)
    divisor: int = attrs.field(default=1, validator=_divisor)
    dynamic: bool = attrs.field(default=True, validator=_bool)
    height: int | None = None
    width: int | None = None
    pad_mode: str = attrs.field(default="replicate", validator=_in(_PADS))
    max_disparity: float | None = attrs.field(default=None, converter=_as_float)
    source: str = attrs.field(default="", validator=_text)

    def __attrs_post_init__(self) -> None:
        self._check_values()
        self._check_output()
        if not self.dynamic:
            for key in ("height", "width"):
                value = getattr(self, key)
                if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_SIDE:
                    raise InputError(f"model description: a static model (dynamic=false) needs {key} in "
                                     f"1..{MAX_SIDE} px, got {value!r}")
                if value % self.divisor:
                    raise InputError(f"model description: {key}={value} is not a multiple of divisor={self.divisor}")
        else:
            for key in ("height", "width"):  # informative for a dynamic model, but a size when given
                value = getattr(self, key)
                if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                    raise InputError(f"model description: {key} must be an integer >= 1 or null, got {value!r}")
        if self.hints_init is not None and not self.hints:
            raise InputError(f"model description: hints_init={self.hints_init!r} needs a hints input (hints=...)")
        names = self.input_names
        if len(set(names)) != len(names):
            raise InputError(f"model description: input names must differ, got {names}")
        if self.output in names:
            raise InputError(f"model description: output {self.output!r} is also named as an input")

    def _check_values(self) -> None:
        """Normalisation: finite, low < high, std > 0, and images neither huge nor constant."""
        if len(self.input_range) != 2 or not self.input_range[0] < self.input_range[1]:
            raise InputError(f"model description: input_range must be (low, high) with low < high, got {self.input_range}")
        _finite(self.input_range, "input_range")
        _finite(self.mean, "mean")
        _finite(self.std, "std")
        if any(s == 0 for s in self.std):
            raise InputError(f"model description: std must not contain 0, got {list(self.std)}")
        if any(s < 0 for s in self.std):
            raise InputError(f"model description: std must be > 0 (a negative std inverts the image), "
                             f"got {list(self.std)}")
        if self.color == "grey" and (len(self.mean) != 1 or len(self.std) != 1):
            raise InputError("model description: a grey model takes one mean and one std value")
        low, high = self.input_range
        channels = max(len(self.mean), len(self.std))
        for c in range(channels):
            m, sd = self.mean[c % len(self.mean)], self.std[c % len(self.std)]
            extremes = max(abs(low - m), abs(high - m)) / sd
            span = (high - low) / sd
            if not (math.isfinite(extremes) and extremes <= MAX_NORMALISED and span >= MIN_SPAN):
                raise InputError(
                    f"model description: input_range={list(self.input_range)}, mean={list(self.mean)}, "
                    f"std={list(self.std)} map the 0..255 images to {(low - m) / sd:.3g}..{(high - m) / sd:.3g} "
                    f"(channel {c}); a network takes values within +-{MAX_NORMALISED:g} that span at least "
                    f"{MIN_SPAN:g}: check the mean and std (they apply after input_range)")

    def _check_output(self) -> None:
        if isinstance(self.disparity_sign, bool) or self.disparity_sign not in (1, -1):
            raise InputError(f"model description: disparity_sign must be 1 or -1, got {self.disparity_sign!r}")
        scale = self.disparity_scale
        lo, hi = SCALE_RANGE
        if isinstance(scale, bool) or not isinstance(scale, numbers.Real) or not lo <= scale <= hi:
            raise InputError(f"model description: disparity_scale must be > 0, a number of pixels per output unit "
                             f"in {lo:g}..{hi:g}, got {scale!r}")
        md = self.max_disparity
        if md is not None:
            if isinstance(md, bool) or not isinstance(md, numbers.Real) or not 0 < md <= MAX_SIDE:
                raise InputError(f"model description: max_disparity must be null or a number of pixels in "
                                 f"(0, {MAX_SIDE}], got {md!r}")

    @property
    def input_names(self) -> list[str]:
        """The graph inputs the runtime feeds: left, right, then context and hints when present."""
        return [self.left, self.right] + ([self.context] if self.context else []) + ([self.hints] if self.hints else [])

    @property
    def channels(self) -> int:
        """Channels of every image input: 1 for grey, else 3."""
        return 1 if self.color == "grey" else 3

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict, with ``format`` first."""
        out: dict[str, Any] = {"format": FORMAT}
        for key, value in attrs.asdict(self).items():
            out[key] = list(value) if isinstance(value, tuple) else value
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str = "model description") -> ModelDescription:
        """Build from a parsed JSON object; unknown keys and a foreign ``format`` are errors."""
        if not isinstance(data, Mapping):
            raise InputError(f"{where}: expected a JSON object, got {type(data).__name__}")
        fmt = data.get("format", FORMAT)
        if fmt != FORMAT:
            raise InputError(f"{where}: format {fmt!r} is not {FORMAT!r}")
        known = {f.name for f in attrs.fields(cls)}
        unknown = sorted(set(data) - known - {"format"})
        if unknown:
            raise InputError(f"{where}: unknown key(s) {unknown}; known keys: {sorted(known)}")
        try:
            return cls(**{k: v for k, v in data.items() if k != "format"})
        except InputError as exc:
            raise InputError(f"{where}: {str(exc).removeprefix('model description: ')}") from None
        except TypeError as exc:
            raise InputError(f"{where}: {exc}") from None

    @classmethod
    def from_json(cls, text: str, *, where: str = "model description") -> ModelDescription:
        """Parse a JSON document (at most `MAX_TEXT` characters, nesting at most 64 deep)."""
        if not isinstance(text, str):
            raise InputError(f"{where}: expected JSON text, got {type(text).__name__}")
        if len(text) > MAX_TEXT:
            raise InputError(f"{where}: {len(text)} characters; a model description is a small JSON object "
                             f"(at most {MAX_TEXT})")
        if _nesting(text) > 64:
            raise InputError(f"{where}: JSON nested more than 64 levels deep; a model description is a flat object")
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, RecursionError) as exc:
            raise InputError(f"{where}: not valid JSON ({exc})") from None
        except ValueError as exc:  # e.g. an integer literal longer than Python's limit
            raise InputError(f"{where}: not a usable JSON document ({exc})") from None
        return cls.from_dict(data, where=where)


def _nesting(text: str) -> int:
    """Deepest bracket nesting of a JSON text, brackets inside strings ignored (no recursion)."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def sidecar_path(model: str | os.PathLike[str]) -> Path:
    """Where the description of ``model`` lives: the same path with the suffix ``.json``."""
    return Path(model).with_suffix(".json")


def read_description(path: str | os.PathLike[str]) -> ModelDescription:
    """Read a description JSON file."""
    p = Path(path)
    if not p.is_file():
        raise MissingFileError(f"model description {p} does not exist")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFileError(f"model description {p}: cannot be read ({exc})") from None
    return ModelDescription.from_json(text, where=f"model description {p}")
