"""PyTorch stereo networks for vpp4dc (a plugin distribution: ``vpp4dc-torch``).

Registers each network under the ``vpp4dc`` entry-point group. torch and the networks'
modules are imported only when a matcher is created, so listing plugins stays fast.
"""

from __future__ import annotations

from typing import Any

import vpp4dc

__version__ = "0.1.0"


def _psmnet(**options: Any) -> Any:
    """PSMNet (Chang & Chen 2018), stacked hourglass, max disparity 192; needs weights=FILE."""
    from .psmnet import PSMNetMatcher

    return PSMNetMatcher(**options)


def _raft_stereo(**options: Any) -> Any:
    """RAFT-Stereo (Lipson et al. 2021), default / realtime / small configs, optional RGB context;
    needs weights=FILE or a shipped name (weights="vpp-synth": trained by vpp4dc on procedural scenes)."""
    from .pretrained import resolve_options
    from .raft_stereo import RAFTStereoMatcher

    return RAFTStereoMatcher(**resolve_options("raft-stereo", options))


def _igev_stereo(**options: Any) -> Any:
    """IGEV-Stereo (Xu et al. 2023), default configuration; needs weights=FILE."""
    from .igev_stereo import IGEVStereoMatcher

    return IGEVStereoMatcher(**options)


@vpp4dc.hookimpl
def register_matchers(register: Any) -> None:
    register("psmnet", _psmnet)
    register("raft-stereo", _raft_stereo)
    register("igev-stereo", _igev_stereo)


@vpp4dc.hookimpl
def register_commands(subparsers: Any) -> None:
    """``vpp4dc export``, ``vpp4dc train`` and ``vpp4dc weights`` (torch is imported only when they run)."""
    from .cli_export import add_command
    from .cli_train import add_train_command
    from .cli_weights import add_weights_command

    add_command(subparsers)
    add_train_command(subparsers)
    add_weights_command(subparsers)
