"""Models that ship inside vpp4dc-onnx, loaded by name: ``create_matcher("onnx", model="vpp-synth")``.

A shipped model is the ONNX export of shipped torch weights (same tag, same weights card), so the
best network runs with the core + onnxruntime alone. The file is package data (nothing is
downloaded) and its sha256 is checked on every load. Each entry is reproducible from the
safetensors of vpp4dc-torch with one command:

```text
python plugins/vpp4dc-torch/tools/ship_onnx.py

>>> from vpp4dc_onnx.shipped import list_models
>>> [m.name for m in list_models()]
['vpp-synth', 'vpp-synth-v2']
```
"""

from __future__ import annotations

import os
from pathlib import Path

import attrs

from vpp4dc.errors import InputError, PluginError

__all__ = ["ShippedModel", "check_model", "get_model", "list_models", "looks_like_a_name", "resolve_model"]

MODELS_DIR = Path(__file__).parent / "models"


@attrs.frozen
class ShippedModel:
    """One shipped ONNX model.

    Attributes:
        name: the tag given as ``model=`` (the torch weights' tag, e.g. ``"vpp-synth"``).
        file: the file name inside ``vpp4dc_onnx/models/``.
        sha256: the file's sha256 (checked on every load).
        weights_sha256: sha256 of the torch weights file it was exported from.
        export: the ``vpp4dc export`` arguments that made it (for the card and the tools script).
        summary: one line for listings.
    """

    name: str
    file: str
    sha256: str
    weights_sha256: str
    export: tuple[str, ...]
    summary: str

    @property
    def path(self) -> Path:
        """The model file inside the installed package."""
        return MODELS_DIR / self.file

    @property
    def card(self) -> Path:
        """The weights card (markdown) beside the file: the torch weights' card, copied."""
        return MODELS_DIR / (Path(self.file).stem + ".md")


_REGISTRY: tuple[ShippedModel, ...] = (
    ShippedModel(
        name="vpp-synth",
        file="raft-stereo-small-vpp-synth.onnx",
        sha256="e7003dd7455b06d7c7401c9226a845dce7878d3d8355d2cabbd5a6e1bfc4a7df",
        weights_sha256="23b6b882e2a0e60d3dc69e7d8b167c735bc7aa2e4ad88c3808533a07a6ed1553",
        export=("raft-stereo", "--weights", "vpp-synth", "--dynamic", "--height", "64", "--width", "96"),
        summary="RAFT-Stereo small (2.86 M), RGB context, refinement from the nearest-interpolated hints "
                "(the vpp-synth weights of vpp4dc-torch, exported to ONNX, float32, 12 iterations)",
    ),
    ShippedModel(
        name="vpp-synth-v2",
        file="raft-stereo-fast-residual-vpp-synth-v2.onnx",
        sha256="79155088ad11cc3a27b3d3c364bf48d4845aef0fca77f8c846c30f224209a65c",
        weights_sha256="b6674a0378c28c025dddae397c47b1992cc502e231eec50398333663c90911a5",
        export=("raft-stereo", "--weights", "vpp-synth-v2", "--dynamic", "--height", "64", "--width", "96"),
        summary="RAFT-Stereo fast-residual (2.91 M, 1/8 resolution), RGB context, refinement from the "
                "linear-interpolated hints (the vpp-synth-v2 weights of vpp4dc-torch, exported to ONNX, "
                "float32, 4 iterations)",
    ),
)


def list_models() -> list[ShippedModel]:
    """The shipped models."""
    return list(_REGISTRY)


def get_model(name: str) -> ShippedModel | None:
    """The entry ``name``, or None when ``name`` is not a shipped model."""
    for m in _REGISTRY:
        if m.name == name:
            return m
    return None


def check_model(entry: ShippedModel) -> Path:
    """The entry's file, after checking it exists and has its sha256 (else [`PluginError`][vpp4dc.errors.PluginError])."""
    from vpp4dc.io import file_sha256

    p = entry.path
    if not p.is_file():
        raise PluginError(f"onnx: the shipped model {entry.name!r} ({p.name}) is missing from the installed "
                          "vpp4dc-onnx; reinstall it")
    digest = file_sha256(p)
    if digest != entry.sha256:
        raise PluginError(f"onnx: the shipped model {entry.name!r} ({p}) has sha256 {digest}, expected "
                          f"{entry.sha256}: the file is damaged or replaced; reinstall vpp4dc-onnx")
    return p


def looks_like_a_name(model: str) -> bool:
    """True for a tag-looking ``model`` value: no path separator and no suffix (``vpp-synth``)."""
    return os.sep not in model and "/" not in model and not Path(model).suffix


def resolve_model(model: str | os.PathLike[str]) -> Path:
    """The ONNX file for ``model=``: a shipped name (sha256-checked) or a local path (returned as is).

    Raises:
        InputError: a tag-looking name that is not shipped (the shipped ones are listed).
        PluginError: the shipped file is missing or damaged.
    """
    text = os.fspath(model)
    if not looks_like_a_name(text):
        return Path(text)
    entry = get_model(text)
    if entry is None:
        if Path(text).exists():
            return Path(text)
        names = ", ".join(m.name for m in _REGISTRY) or "(none)"
        raise InputError(f"onnx: model={text!r} is neither a .onnx file nor a shipped model name; shipped: "
                         f"{names} (or give the local path of a model from `vpp4dc export`)")
    return check_model(entry)
