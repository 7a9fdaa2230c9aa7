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
from typing import TYPE_CHECKING

from vpp4dc.errors import InputError

if TYPE_CHECKING:
    import torch

__all__ = ["average_checkpoints", "average_state_dicts"]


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
    """The uniform mean of the networks in these checkpoint files: a run's ``step_*.pt`` (its
    ``"model"``), a plain state dict or ``.safetensors``, each read as every matcher reads weights
    ([`vpp4dc_torch.common.load_state_dict`][vpp4dc_torch.common.load_state_dict]: ``weights_only=True``, never pickle),
    then [`average_state_dicts`][vpp4dc_torch.averaging.average_state_dicts].

    Raises:
        MissingFileError: a file does not exist.
        PluginError: a file holds no ``{name: tensor}`` state dict.
        InputError: the files hold different networks.
    """
    from .common import load_state_dict

    states = [load_state_dict(p, network="average", where="a vpp4dc train run") for p in paths]
    return average_state_dicts(states, names=[os.fspath(p) for p in paths])
