"""Weights that ship with vpp4dc-torch, loaded by name (as timm's ``pretrained_cfg`` tags).

``create_matcher("raft-stereo", weights="vpp-synth")`` resolves the name to the float16
safetensors file inside this package, checks its sha256 and fills in the matcher options the
weights were trained with (their configuration, the RGB context, the input range, the
initial disparity from the hints). Nothing is downloaded: the file is part of the wheel.

Each entry has a weights card (``vpp4dc_torch/weights/<file>.md``, also in ``docs/weights.md``):
data, steps, hyper-parameters, validation curve and sha256.

    ```pycon
    >>> from vpp4dc_torch.pretrained import list_weights
    >>> [w.name for w in list_weights("raft-stereo")]
    ['vpp-synth', 'vpp-synth-v2']

    ```
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import attrs

from vpp4dc.errors import InputError, PluginError

__all__ = ["PretrainedWeights", "cards_page", "check_file", "get_weights", "list_weights", "looks_like_path", "resolve_options",
           "shipped_entry_of_file"]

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
    PretrainedWeights(
        name="vpp-synth-v2",
        matcher="raft-stereo",
        file="raft-stereo-fast-residual-vpp-synth-v2.safetensors",
        sha256="b6674a0378c28c025dddae397c47b1992cc502e231eec50398333663c90911a5",
        options={"config": "fast-residual", "context_variant": True, "normalize": True, "init_from_hints": True,
                 "init": "linear", "iters": 4},
        fixed=("config", "context_variant", "normalize", "init_from_hints"),
        summary="RAFT-Stereo fast-residual (2.91 M; 1/8 resolution), RGB context, refinement from the "
                "linear-interpolated hints, 4 iterations; v1 warm start, frozen encoders, mean of two runs' checkpoints; "
                "procedural scenes only",
    ),
)

def cards_page() -> str:
    """The documentation page of the shipped weights (``docs/weights.md``): every card, in
    registry order."""
    cards = [w.card.read_text(encoding="utf-8").rstrip("\n") for w in _REGISTRY]
    return "\n\n---\n\n".join(cards) + "\n"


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
    """The entry's file, after checking it exists and has its sha256 (else [`PluginError`][vpp4dc.errors.PluginError])."""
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


def looks_like_path(weights: str) -> bool:
    """True when ``weights`` names a file: it holds a path separator or has a suffix
    (``./vpp-synth``, ``ckpt/raft.pth``, ``raft.safetensors``); a bare word is a tag."""
    return os.sep in weights or "/" in weights or (os.altsep or "/") in weights or bool(Path(weights).suffix)


def shipped_entry_of_file(matcher: str, path: str | os.PathLike[str]) -> PretrainedWeights | None:
    """The shipped entry of ``matcher`` whose file ``path`` is (the installed file itself, or a
    copy: same size and sha256), or None."""
    from vpp4dc.io import file_sha256

    p = Path(path)
    try:
        size = p.stat().st_size
    except OSError:
        return None
    for entry in list_weights(matcher):
        try:
            if entry.path.is_file() and (p.resolve() == entry.path.resolve() or (
                    size == entry.path.stat().st_size and file_sha256(p) == entry.sha256)):
                return entry
        except OSError:
            continue
    return None


def _entry_options(matcher: str, entry: PretrainedWeights, out: dict[str, Any]) -> dict[str, Any]:
    for key in entry.fixed:
        if key in out and out[key] != entry.options[key]:
            raise InputError(f"{matcher}: weights={entry.name!r} were trained with {key}={entry.options[key]!r}; "
                             f"{key}={out[key]!r} cannot run them (leave {key} out)")
    return {**entry.options, **out}


def resolve_options(matcher: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """``options`` with a registered ``weights=`` tag replaced by its file and its options filled in.

    Tags and paths are never confused: a bare word (no path separator, no suffix) is a tag,
    even when a file of that name exists in the working directory (give ``./NAME`` for the
    file); an unregistered bare word raises, listing the registered tags. A path is left
    alone (the matcher reports a missing file), except a path to a shipped weights file (the
    installed file or a copy with its sha256), which gets its card's options as the tag does.

    Raises:
        InputError: an unknown tag, or an option that contradicts the weights (e.g. ``config``).
        PluginError: the shipped file is missing or its sha256 does not match.
    """
    out = dict(options)
    weights = out.get("weights")
    if isinstance(weights, os.PathLike):
        weights = os.fspath(weights)
    if not isinstance(weights, str) or not weights:
        return out
    if looks_like_path(weights):
        shipped = shipped_entry_of_file(matcher, weights)
        return out if shipped is None else _entry_options(matcher, shipped, out)
    entry = get_weights(matcher, weights)
    if entry is None:
        names = [w.name for w in list_weights(matcher)] or ["(none)"]
        local = (f" (a bare word is a tag, never a file: give the file {weights!r} here as ./{weights})"
                 if os.path.exists(weights) else " (or give the local path of a checkpoint)")
        raise InputError(f"{matcher}: weights={weights!r} is neither a file nor a shipped name; shipped: "
                         f"{', '.join(names)}{local}")
    merged = _entry_options(matcher, entry, out)
    merged["weights"] = str(check_file(entry))
    return merged
