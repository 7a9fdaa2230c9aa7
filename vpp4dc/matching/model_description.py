"""The description of an exported stereo model: what a runtime needs to feed it and read it.

A stereo network exported to a graph format (ONNX) loses everything its Python wrapper knew:
which input is the left view, the layout and value range it expects, whether it reads a
context image, the sign and scale of its output and the multiple its sizes must have. A
:class:`ModelDescription` says all of that in a small JSON document stored beside the model
(``model.onnx`` -> ``model.json``) or in the model's metadata under the key ``"vpp4dc"``.

``vpp4dc export`` writes one for every model it exports; for a third-party model write it by
hand (see ``docs/onnx.md``). Pure Python (attrs + json): no runtime is imported here.

The value pipeline for each input image (vpp4dc's images are ``(H, W, C)`` float 0..255, RGB)::

    x = image converted to ``color`` (rgb / bgr / grey)
    x = low + (high - low) * x / 255          # input_range = (low, high)
    x = (x - mean[c]) / std[c]                # per channel
    x -> ``layout`` (NCHW or NHWC), float32

and the output: ``disparity_px = disparity_sign * disparity_scale * output``, left-referenced,
at the input resolution.

A model that reads the sparse hints (``hints`` names its input) takes them as the hints'
virtual disparity map ``(N, 1, H, W)`` float32 pixels, in the same layout position as the
images (NCHW: ``(N, 1, H, W)``; NHWC: ``(N, H, W, 1)``). The runtime first fills it as
``hints_init`` says: ``"nearest"`` / ``"linear"`` interpolate the valid hints (finite and
> 0) over the whole frame with :func:`vpp4dc.completion.baselines.nearest_interpolation` /
``linear_interpolation`` (all zeros when there is no hint), None feeds the raw map with 0
where there is no hint. The map is padded with edge replication (whatever ``pad_mode`` says
for the images) and never normalised.
"""

from __future__ import annotations

import json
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


def _in(choices: Sequence[str]) -> Any:
    def check(inst: Any, attribute: attrs.Attribute, value: Any) -> None:  # type: ignore[type-arg]
        if value not in choices:
            raise InputError(f"model description: {attribute.name} must be one of {list(choices)}, got {value!r}")
    return check


def _hints_init(inst: Any, attribute: attrs.Attribute, value: Any) -> None:  # type: ignore[type-arg]
    if value is not None and value not in _HINTS_INIT:
        raise InputError(f"model description: hints_init must be one of {list(_HINTS_INIT)} or null, got {value!r}")


def _positive_int(inst: Any, attribute: attrs.Attribute, value: Any) -> None:  # type: ignore[type-arg]
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"model description: {attribute.name} must be an integer >= 1, got {value!r}")


def _one_or_three(value: Any, name: str) -> tuple[float, ...]:
    if isinstance(value, (int, float)):
        return (float(value),)
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"model description: {name} must be a number or a list of numbers, got {value!r}") from None
    if len(out) not in (1, 3):
        raise InputError(f"model description: {name} must have 1 or 3 values, got {len(out)}")
    return out


def _mean(value: Any) -> tuple[float, ...]:
    return _one_or_three(value, "mean")


def _std(value: Any) -> tuple[float, ...]:
    return _one_or_three(value, "std")


def _float_pair(value: Any) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in value)
    except (TypeError, ValueError):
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

    name: str = "stereo-model"
    left: str = "left"
    right: str = "right"
    context: str | None = None
    hints: str | None = None
    hints_init: str | None = attrs.field(default=None, validator=_hints_init)
    output: str = "disparity"
    layout: str = attrs.field(default="NCHW", validator=_in(_LAYOUTS))
    color: str = attrs.field(default="rgb", validator=_in(_COLORS))
    input_range: tuple[float, float] = attrs.field(default=(0.0, 255.0), converter=_float_pair)
    mean: tuple[float, ...] = attrs.field(default=(0.0,), converter=_mean)
    std: tuple[float, ...] = attrs.field(default=(1.0,), converter=_std)
    disparity_sign: int = 1
    disparity_scale: float = 1.0
    divisor: int = attrs.field(default=1, validator=_positive_int)
    dynamic: bool = True
    height: int | None = None
    width: int | None = None
    pad_mode: str = attrs.field(default="replicate", validator=_in(_PADS))
    max_disparity: float | None = None
    source: str = ""

    def __attrs_post_init__(self) -> None:
        if len(self.input_range) != 2 or not self.input_range[0] < self.input_range[1]:
            raise InputError(f"model description: input_range must be (low, high) with low < high, got {self.input_range}")
        if any(s == 0 for s in self.std):
            raise InputError(f"model description: std must not contain 0, got {self.std}")
        if self.color == "grey" and (len(self.mean) != 1 or len(self.std) != 1):
            raise InputError("model description: a grey model takes one mean and one std value")
        if self.disparity_sign not in (1, -1):
            raise InputError(f"model description: disparity_sign must be 1 or -1, got {self.disparity_sign!r}")
        if not self.disparity_scale > 0:
            raise InputError(f"model description: disparity_scale must be > 0, got {self.disparity_scale!r}")
        if not self.dynamic:
            for key in ("height", "width"):
                value = getattr(self, key)
                if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                    raise InputError(f"model description: a static model (dynamic=false) needs {key} >= 1, got {value!r}")
                if value % self.divisor:
                    raise InputError(f"model description: {key}={value} is not a multiple of divisor={self.divisor}")
        if self.hints_init is not None and not self.hints:
            raise InputError(f"model description: hints_init={self.hints_init!r} needs a hints input (hints=...)")
        names = self.input_names
        if len(set(names)) != len(names):
            raise InputError(f"model description: input names must differ, got {names}")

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
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{where}: not valid JSON ({exc})") from None
        return cls.from_dict(data, where=where)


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
