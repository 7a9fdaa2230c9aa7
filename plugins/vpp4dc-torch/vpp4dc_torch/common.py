"""Shared pieces of the torch matchers: safe checkpoint loading and image <-> tensor conversion."""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from vpp4dc.errors import InputError, MissingFileError, PluginError


def load_state_dict(
    path: str | os.PathLike[str] | None, *, network: str, where: str, strip: Iterable[str] = ("module.",)
) -> dict[str, torch.Tensor]:
    """Read a checkpoint as a flat ``{key: tensor}`` dict without running pickled code.

    Accepts a plain state dict or one wrapped as ``{"state_dict": ...}`` / ``{"model": ...}``,
    with DataParallel's ``module.`` prefix or not, fp32 or fp16.

    Args:
        path: the local checkpoint file (``.pth``/``.pt``/``.tar`` via
            ``torch.load(weights_only=True)``, or ``.safetensors`` when safetensors is installed).
        network: the network's name, for messages.
        where: where the official weights are published, for the "no weights" message.
        strip: key prefixes to remove.

    Raises:
        InputError: no path given.
        MissingFileError: the file does not exist.
        PluginError: the file is not a plain tensor checkpoint (e.g. a pickle that would run code).
    """
    if path is None or str(path) == "":
        raise InputError(
            f"{network}: weights=... is required: give the local path of a checkpoint (the official weights are "
            f"published at {where}; vpp4dc never downloads anything at run time)"
        )
    p = Path(path)
    if not p.is_file():
        raise MissingFileError(f"{network}: weights file {p} does not exist")
    if p.suffix == ".safetensors":
        try:
            from safetensors.torch import load_file
        except ImportError:
            raise PluginError(f"{network}: {p} is a safetensors file; pip install safetensors to read it") from None
        try:
            obj: Any = load_file(str(p))
        except Exception as exc:  # SafetensorError (corrupt header, a pickle renamed), OSError: nothing ran
            first = (str(exc).strip().splitlines() or ["(no message)"])[0][:200]
            raise PluginError(f"{network}: refused to load {p}: it is not a valid safetensors file "
                              f"(truncated, corrupt or another format; {type(exc).__name__}: {first})") from None
    else:
        try:
            obj = torch.load(p, map_location="cpu", weights_only=True)
        except Exception as exc:  # weights_only=True ran no code; whatever failed, the file is refused
            first = (str(exc).strip().splitlines() or ["(no message)"])[0][:200]
            kind = "truncated or empty" if isinstance(exc, EOFError) else "not a plain tensor checkpoint readable with weights_only=True"
            raise PluginError(f"{network}: refused to load {p}: it is {kind} ({type(exc).__name__}: {first})") from None
    for wrapper in ("state_dict", "model", "model_state_dict"):
        if isinstance(obj, Mapping) and wrapper in obj and isinstance(obj[wrapper], Mapping):
            obj = obj[wrapper]
            break
    if not isinstance(obj, Mapping) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise PluginError(f"{network}: {p} does not hold a {{name: tensor}} state dict")
    out: dict[str, torch.Tensor] = {}
    prefixes = tuple(strip)
    for key, value in obj.items():
        for prefix in prefixes:
            if key.startswith(prefix):
                key = key[len(prefix):]
        out[key] = value
    return out


def load_into(module: torch.nn.Module, state: Mapping[str, torch.Tensor], *, network: str, source: str = "") -> None:
    """``module.load_state_dict(state)`` with an error naming the first mismatching keys and shapes."""
    own = module.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(v.shape)}"
              for k, v in own.items() if k in state and tuple(state[k].shape) != tuple(v.shape)]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing key(s), e.g. {missing[:5]}")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected key(s), e.g. {unexpected[:5]}")
        if shapes:
            parts.append(f"{len(shapes)} shape mismatch(es), e.g. {shapes[:3]}")
        raise PluginError(f"{network}: checkpoint {source} does not fit the model: " + "; ".join(parts))
    module.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()}, strict=True)


def image_to_tensor(image: NDArray[np.float32], device: torch.device | str = "cpu") -> torch.Tensor:
    """``(H, W, C)`` float 0..255 (C = 1 or 3) -> ``(1, 3, H, W)`` float32 tensor, 0..255."""
    arr = np.asarray(image, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] not in (1, 3):
        raise InputError(f"expected an (H, W, 1|3) image, got shape {np.shape(image)}")
    if arr.shape[2] == 1:
        arr = np.repeat(arr, 3, axis=2)
    return torch.from_numpy(np.ascontiguousarray(arr.transpose(2, 0, 1)))[None].to(device)


def pad_amounts(h: int, w: int, divisor: int) -> tuple[int, int]:
    """Rows and columns to add so both sides are multiples of ``divisor``."""
    return (-h) % divisor, (-w) % divisor


def resolve_device(device: str | None) -> torch.device:
    """``"cpu"``, ``"cuda"`` (error if absent) or None (= cuda when available, else cpu)."""
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device={device!r}: no CUDA device is available here")
    return dev
