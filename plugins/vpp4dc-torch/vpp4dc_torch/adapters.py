"""What ``vpp4dc train`` needs to know of each network, in one adapter per network.

An adapter says how to check a [`TrainConfig`][vpp4dc_torch.train.TrainConfig] for the network (its
crop rule and the options it cannot take), build the module, prepare a batch and run it (with
the network's own input preparation: [`vpp4dc_torch.raft_stereo.prepare_images`][vpp4dc_torch.raft_stereo.prepare_images],
[`vpp4dc_torch.psmnet.normalize_images`][vpp4dc_torch.psmnet.normalize_images], the functions inference and export use), compute
its training loss, and which matcher options run the exported weights (``model.json``).
[`vpp4dc_torch.train`][vpp4dc_torch.train] dispatches through [`adapter_for`][vpp4dc_torch.adapters.adapter_for] and never branches on a name.

Batches are dicts of tensors: ``left``, ``right``, ``context`` ``(B, 3, H, W)`` 0..255,
``init``, ``disparity`` ``(B, 1, H, W)`` px and ``valid`` ``(B, 1, H, W)`` bool.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import torch
from torch import nn

from vpp4dc.errors import InputError

from .psmnet import PSMNet, add_bn_counters, normalize_images
from .psmnet import WEIGHTS_WHERE as PSMNET_WEIGHTS_WHERE
from .raft_stereo import CONFIGS, RAFTStereo, prepare_images

if TYPE_CHECKING:
    from .train import TrainConfig

__all__ = ["ADAPTERS", "PSMNET_LOSS_WEIGHTS", "PSMNET_MAX_DISPARITY", "PSMNetTraining", "RAFTStereoTraining",
           "TrainingAdapter", "adapter_for", "psmnet_loss", "sequence_loss", "under_prefixes"]


def under_prefixes(name: str, prefixes: Sequence[str]) -> bool:
    """True when the parameter ``name`` is one of ``prefixes`` or lies under one (``"fnet"``
    covers ``"fnet.conv1.weight"``, not ``"fnet2.weight"``)."""
    return any(name == pre or name.startswith(pre + ".") for pre in prefixes)

PSMNET_LOSS_WEIGHTS = (0.5, 0.7, 1.0)   # the official PSMNet training weights of its three outputs
PSMNET_MAX_DISPARITY = 192


def sequence_loss(predictions: Sequence[torch.Tensor], disparity: torch.Tensor, valid: torch.Tensor,
                  gamma: float = 0.9, relative_weight: float = 0.0) -> torch.Tensor:
    """RAFT's sequence loss: ``sum_i gamma^(n-1-i) · mean |d_i - gt|`` over valid pixels.

    ``predictions`` are flows (negative disparity) ``(B, 1, H, W)`` per iteration. With
    ``relative_weight`` w > 0 each pixel's error is ``|d_i - gt| · (1 + w / max(gt, 1))``.
    """
    n = len(predictions)
    if n == 0:
        raise InputError("sequence_loss: no predictions")
    v = valid.bool()
    count = v.sum().clamp(min=1)
    loss = disparity.new_zeros(())
    for i, flow in enumerate(predictions):
        err = (-flow.float() - disparity).abs()
        if relative_weight:
            err = err * (1.0 + relative_weight / disparity.clamp(min=1.0))
        loss = loss + gamma ** (n - 1 - i) * (err * v).sum() / count
    return loss


def psmnet_loss(predictions: Sequence[torch.Tensor], disparity: torch.Tensor, valid: torch.Tensor,
                max_disparity: int = 192) -> torch.Tensor:
    """PSMNet's training loss: smooth-L1 of its three outputs weighted 0.5 / 0.7 / 1.0.

    ``predictions``: three ``(B, H, W)`` disparities; ``disparity``, ``valid``: ``(B, 1, H, W)``;
    pixels at or beyond ``max_disparity`` are ignored, as in the official code.
    """
    if len(predictions) != len(PSMNET_LOSS_WEIGHTS):
        raise InputError(f"psmnet_loss: expected {len(PSMNET_LOSS_WEIGHTS)} predictions, got {len(predictions)}")
    gt = disparity[:, 0]
    v = valid[:, 0].bool() & (gt < max_disparity)
    if not bool(v.any()):
        return disparity.new_zeros(()) * sum(p.sum() for p in predictions)
    total: torch.Tensor = sum(w * nn.functional.smooth_l1_loss(p[v], gt[v])  # type: ignore[assignment]
                              for w, p in zip(PSMNET_LOSS_WEIGHTS, predictions))
    return total


class TrainingAdapter(Protocol):
    """One trainable network, as ``vpp4dc train`` sees it."""

    def check(self, cfg: TrainConfig) -> None:
        """Raise [`InputError`][vpp4dc.errors.InputError] for options the network cannot train with."""
        ...

    def describe(self, cfg: TrainConfig) -> str:
        """The network's name in the log and the plot title, e.g. ``raft-stereo/small``."""
        ...

    def build(self, cfg: TrainConfig, device: torch.device) -> nn.Module:
        """The module for ``device`` (still on the CPU), with ``cfg.init_weights`` loaded; the
        caller seeds torch first and moves it."""
        ...

    def run(self, model: nn.Module, batch: dict[str, torch.Tensor], cfg: TrainConfig, iters: int,
            predictions: list[torch.Tensor] | None = None) -> torch.Tensor:
        """The final disparity ``(B, 1, H, W)`` px; ``predictions`` collects what [`loss`][vpp4dc_torch.adapters.TrainingAdapter.loss] reads."""
        ...

    def loss(self, cfg: TrainConfig, predictions: Sequence[torch.Tensor], batch: dict[str, torch.Tensor]
             ) -> torch.Tensor:
        """The scalar training loss of the collected ``predictions``."""
        ...

    def matcher_options(self, cfg: TrainConfig) -> dict[str, Any]:
        """The registry matcher's options that run the exported weights (``model.json``'s ``options``)."""
        ...


class RAFTStereoTraining:
    """RAFT-Stereo in its RGB-context form (designs 1 and 2): sequence loss over the iterations."""

    def check(self, cfg: TrainConfig) -> None:
        if cfg.config not in CONFIGS:
            raise InputError(f"config: one of {sorted(CONFIGS)}, got {cfg.config!r}")
        if CONFIGS[cfg.config]["shared_backbone"]:
            raise InputError(f"config {cfg.config!r} shares the backbone, so it cannot read the RGB context; "
                             "train 'tiny', 'small' or 'default'")

    def describe(self, cfg: TrainConfig) -> str:
        return f"{cfg.matcher}/{cfg.config}"

    def build(self, cfg: TrainConfig, device: torch.device) -> nn.Module:
        from .common import load_into, load_state_dict

        model = RAFTStereo(cfg.config, corr="reg", mixed_precision=cfg.mixed_precision and device.type == "cuda")
        if cfg.init_weights:
            state = load_state_dict(cfg.init_weights, network="raft-stereo", where="a vpp4dc train run")
            if cfg.init_partial:
                own = model.state_dict()
                fits = {k: v for k, v in state.items() if k in own and tuple(v.shape) == tuple(own[k].shape)}
                fresh = sorted(k for k in own if k not in fits)
                stuck = [k for k in fresh if under_prefixes(k, cfg.freeze)]
                if stuck:
                    raise InputError(f"freeze: {stuck} are not in {Path(cfg.init_weights).name}, so they would "
                                     "stay at their random initial values; freeze less or warm-start them")
                print(f"init_partial: {len(fits)} tensors from {Path(cfg.init_weights).name}, "
                      f"{len(fresh)} fresh: {fresh}", flush=True)
                state = {**own, **fits}
            load_into(model, state, network="raft-stereo", source=cfg.init_weights)
        elif cfg.zero_init_head:
            head = model.update_block.flow_head.conv2
            with torch.no_grad():
                head.weight.zero_()
                if head.bias is not None:
                    head.bias.zero_()
        return model

    def run(self, model: nn.Module, batch: dict[str, torch.Tensor], cfg: TrainConfig, iters: int,
            predictions: list[torch.Tensor] | None = None) -> torch.Tensor:
        n = cfg.normalize
        init = batch["init"] if cfg.init_from_hints else None
        _, flow_up = model(prepare_images(batch["left"], normalize=n), prepare_images(batch["right"], normalize=n),
                           iters=iters, context=prepare_images(batch["context"], normalize=n),
                           init_disparity=init, predictions=predictions)
        return -flow_up

    def loss(self, cfg: TrainConfig, predictions: Sequence[torch.Tensor], batch: dict[str, torch.Tensor]
             ) -> torch.Tensor:
        return sequence_loss(predictions, batch["disparity"], batch["valid"], cfg.gamma, cfg.relative_weight)

    def matcher_options(self, cfg: TrainConfig) -> dict[str, Any]:
        options: dict[str, Any] = {"config": cfg.config, "context_variant": True, "normalize": cfg.normalize,
                                   "iters": cfg.val_iters, "init_from_hints": cfg.init_from_hints}
        if cfg.init_from_hints:   # a "mixed" run runs with the nearest interpolation
            options["init"] = "linear" if cfg.augmentation.get("init") == "linear" else "nearest"
        return options


class PSMNetTraining:
    """PSMNet (design 3, fine-tuned, typically from its KITTI 2015 weights): the official
    0.5 / 0.7 / 1.0 smooth-L1 loss; crops of at least 256 x 256, multiples of 16."""

    def check(self, cfg: TrainConfig) -> None:
        if cfg.init_from_hints:
            raise InputError("init_from_hints: PSMNet has no initial-disparity input (RAFT-Stereo only)")
        if min(cfg.crop) < 256 or cfg.crop[0] % 16 or cfg.crop[1] % 16:
            raise InputError(f"crop: PSMNet needs crops of at least 256 x 256 (its spatial pyramid pools "
                             f"64 x 64 cells at 1/4 resolution), got {cfg.crop[0]} x {cfg.crop[1]}")

    def describe(self, cfg: TrainConfig) -> str:
        return cfg.matcher

    def build(self, cfg: TrainConfig, device: torch.device) -> nn.Module:
        from .common import load_into, load_state_dict

        model = PSMNet(PSMNET_MAX_DISPARITY)
        if cfg.init_weights:
            state = load_state_dict(cfg.init_weights, network="psmnet", where=PSMNET_WEIGHTS_WHERE)
            load_into(model, add_bn_counters(model, state), network="psmnet", source=cfg.init_weights)
        return model

    def run(self, model: nn.Module, batch: dict[str, torch.Tensor], cfg: TrainConfig, iters: int,
            predictions: list[torch.Tensor] | None = None) -> torch.Tensor:
        out: torch.Tensor = model(normalize_images(batch["left"]), normalize_images(batch["right"]),
                                  predictions=predictions)
        return out[:, None]

    def loss(self, cfg: TrainConfig, predictions: Sequence[torch.Tensor], batch: dict[str, torch.Tensor]
             ) -> torch.Tensor:
        return psmnet_loss(predictions, batch["disparity"], batch["valid"], PSMNET_MAX_DISPARITY)

    def matcher_options(self, cfg: TrainConfig) -> dict[str, Any]:
        return {"max_disparity": PSMNET_MAX_DISPARITY}


#: The trainable networks by registry name.
ADAPTERS: dict[str, TrainingAdapter] = {"raft-stereo": RAFTStereoTraining(), "psmnet": PSMNetTraining()}


def adapter_for(matcher: str) -> TrainingAdapter:
    """The adapter of ``matcher`` (a registry name); [`InputError`][vpp4dc.errors.InputError] listing the trainable ones."""
    try:
        return ADAPTERS[matcher]
    except KeyError:
        raise InputError(f"matcher: vpp4dc train can train {list(ADAPTERS)}, got {matcher!r}") from None
