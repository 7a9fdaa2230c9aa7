"""Weight averaging: the uniform mean of several checkpoints of one network (as SWA, a "model soup").

The mean of a run's later checkpoints, or of several runs fine-tuned from the same warm start,
is often better than any one of them (docs/training.md measures it for vpp-synth v2). One
implementation, used by ``benchmarks/average_checkpoints.py`` and by the tool that ships weights:

```pycon
>>> state = average_checkpoints(["run/checkpoints/step_000750.pt", "run/checkpoints/step_001000.pt"])  # doctest: +SKIP
```
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from vpp4dc.errors import DataFileError, InputError, MissingFileError

if TYPE_CHECKING:
    import torch

__all__ = ["average_checkpoints", "average_state_dicts", "load_model_state"]


def load_model_state(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """The network's state dict in a checkpoint: a run's ``step_*.pt`` (its ``"model"``), a
    ``.pt`` of a plain state dict, or a ``.safetensors`` file. Read with
    ``torch.load(weights_only=True)`` (never pickle).

    Raises:
        MissingFileError: no such file.
        DataFileError: the file holds no tensors by name.
    """
    import torch

    p = Path(os.fspath(path))
    if not p.is_file():
        raise MissingFileError(f"{p}: no such checkpoint")
    if p.suffix == ".safetensors":
        from safetensors.torch import load_file

        return dict(load_file(str(p)))
    state = torch.load(p, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and isinstance(state.get("model"), dict):
        state = state["model"]
    if not isinstance(state, dict) or not state or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise DataFileError(f"{p}: not a checkpoint (expected a state dict of tensors, or a run's step_*.pt)")
    return dict(state)


def average_state_dicts(states: Sequence[Mapping[str, torch.Tensor]],
                        names: Sequence[str] | None = None) -> dict[str, torch.Tensor]:
    """The uniform mean of state dicts of one network.

    Every floating-point tensor is averaged in float64 and stored in its own dtype; the others
    (e.g. BatchNorm's ``num_batches_tracked``) are taken from the first state.

    Args:
        states: one or more state dicts with the same names and shapes.
        names: a label per state for the errors (default: its index).

    Raises:
        InputError: no state, or one whose tensors differ by name, shape or dtype from the first's.
    """
    if not states:
        raise InputError("average: no checkpoint given")
    labels = list(names) if names is not None else [f"state {i}" for i in range(len(states))]
    first = states[0]
    for label, state in zip(labels, states):
        if set(state) != set(first):
            missing, extra = sorted(set(first) - set(state)), sorted(set(state) - set(first))
            raise InputError(f"average: {label} is another network than {labels[0]} "
                             f"(missing {missing[:3]}, extra {extra[:3]})")
        for k, v in first.items():
            if state[k].shape != v.shape or state[k].dtype != v.dtype:
                raise InputError(f"average: {label}: {k} is {tuple(state[k].shape)} {state[k].dtype}, "
                                 f"{labels[0]} has {tuple(v.shape)} {v.dtype}")
    import torch

    return {k: (torch.stack([s[k].double() for s in states]).mean(dim=0).to(v.dtype) if v.is_floating_point()
                else v.clone())
            for k, v in first.items()}


def average_checkpoints(paths: Sequence[str | os.PathLike[str]]) -> dict[str, torch.Tensor]:
    """The uniform mean of the networks in these checkpoint files
    ([`load_model_state`][vpp4dc_torch.averaging.load_model_state], then
    [`average_state_dicts`][vpp4dc_torch.averaging.average_state_dicts])."""
    return average_state_dicts([load_model_state(p) for p in paths], names=[os.fspath(p) for p in paths])
