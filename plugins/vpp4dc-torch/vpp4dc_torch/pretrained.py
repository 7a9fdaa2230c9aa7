"""Weights that ship with vpp4dc-torch, loaded by name (as timm's ``pretrained_cfg`` tags).

``create_matcher("raft-stereo", weights="vpp-synth")`` resolves the name to the float16
safetensors file inside this package, checks its sha256 and fills in the matcher options the
weights were trained with (their configuration, the RGB context, the input range, the
initial disparity from the hints). Nothing is downloaded: the file is part of the wheel.

Each entry has a weights card (``vpp4dc_torch/weights/<file>.md``, also in ``docs/weights.md``):
data, steps, hyper-parameters, validation curve and sha256.

    >>> from vpp4dc_torch.pretrained import list_weights
    >>> [w.name for w in list_weights("raft-stereo")]
    ['vpp-synth']
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import attrs

from vpp4dc.errors import InputError, PluginError

__all__ = ["PretrainedWeights", "check_file", "get_weights", "list_weights", "resolve_options"]

WEIGHTS_DIR = Path(__file__).parent / "weights"


@attrs.frozen
class PretrainedWeights:
    """One shipped set of weights.

    Attributes:
        name: the tag given as ``weights=`` (e.g. ``"vpp-synth"``).
        matcher: the registry name of the network that runs them.
        file: the file name inside ``vpp4dc_torch/weights/``.
        sha256: the file's sha256 (checked on every load).
        options: the matcher options the weights need (fixed ones raise if contradicted).
        fixed: the keys of ``options`` a user may not change (they describe the weights);
            the others (``iters``) are defaults.
        summary: one line for listings.
    """

    name: str
    matcher: str
    file: str
    sha256: str
    options: Mapping[str, Any]
    fixed: tuple[str, ...]
    summary: str

    @property
    def path(self) -> Path:
        """The weights file inside the installed package."""
        return WEIGHTS_DIR / self.file

    @property
    def card(self) -> Path:
        """The weights card (markdown) beside the file."""
        return WEIGHTS_DIR / (Path(self.file).stem + ".md")


_REGISTRY: tuple[PretrainedWeights, ...] = (
    PretrainedWeights(
        name="vpp-synth",
        matcher="raft-stereo",
        file="raft-stereo-small-vpp-synth.safetensors",
        sha256="23b6b882e2a0e60d3dc69e7d8b167c735bc7aa2e4ad88c3808533a07a6ed1553",
        options={"config": "small", "context_variant": True, "normalize": True, "init_from_hints": True,
                 "init": "nearest", "iters": 12},
        fixed=("config", "context_variant", "normalize", "init_from_hints", "init"),
        summary="RAFT-Stereo small (2.86 M), RGB context, refinement from the nearest-interpolated hints; "
                "trained by vpp4dc train on procedural scenes only",
    ),
)

def list_weights(matcher: str | None = None) -> list[PretrainedWeights]:
    """The shipped weights (of ``matcher``, or all)."""
    return [w for w in _REGISTRY if matcher is None or w.matcher == matcher]


def get_weights(matcher: str, name: str) -> PretrainedWeights | None:
    """The entry ``name`` of ``matcher``, or None when ``name`` is not a registered tag."""
    for w in _REGISTRY:
        if w.matcher == matcher and w.name == name:
            return w
    return None


def check_file(entry: PretrainedWeights) -> Path:
    """The entry's file, after checking it exists and has its sha256 (else :class:`PluginError`)."""
    from vpp4dc.io import file_sha256

    p = entry.path
    if not p.is_file():
        raise PluginError(f"{entry.matcher}: the shipped weights {entry.name!r} ({p.name}) are missing from the "
                          "installed vpp4dc-torch; reinstall it")
    digest = file_sha256(p)   # hashed once per file version and process
    if digest != entry.sha256:
        raise PluginError(f"{entry.matcher}: the shipped weights {entry.name!r} ({p}) have sha256 {digest}, "
                          f"expected {entry.sha256}: the file is damaged or replaced; reinstall vpp4dc-torch")
    return p


def resolve_options(matcher: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """``options`` with a registered ``weights=`` tag replaced by its file and its options filled in.

    A ``weights`` value that is an existing file, or not a registered tag, is left alone (the
    matcher reports a missing file). A tag-looking name (no path separator, no suffix) that is
    not registered raises, listing the registered ones.

    Raises:
        InputError: an unknown tag, or an option that contradicts the weights (e.g. ``config``).
        PluginError: the shipped file is missing or its sha256 does not match.
    """
    out = dict(options)
    weights = out.get("weights")
    if not isinstance(weights, str) or not weights or os.path.exists(weights):
        return out
    entry = get_weights(matcher, weights)
    if entry is None:
        if os.sep not in weights and "/" not in weights and not Path(weights).suffix:
            names = [w.name for w in list_weights(matcher)] or ["(none)"]
            raise InputError(f"{matcher}: weights={weights!r} is neither a file nor a shipped name; shipped: "
                             f"{', '.join(names)} (or give the local path of a checkpoint)")
        return out
    for key in entry.fixed:
        if key in out and out[key] != entry.options[key]:
            raise InputError(f"{matcher}: weights={entry.name!r} were trained with {key}={entry.options[key]!r}; "
                             f"{key}={out[key]!r} cannot run them (leave {key} out)")
    merged = {**entry.options, **out}
    merged["weights"] = str(check_file(entry))
    return merged
