"""Layers shared by the torch networks (RAFT-Stereo, IGEV-Stereo): residual encoder stages,
the context-biased ConvGRU, the flow/disparity head, GRU-level resampling and input padding.

Class and attribute names are those of the published checkpoints' keys (``conv1``, ``norm1``,
``convz``, ...), so moving a layer here changes no parameter name.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["ConvGRU", "FlowHead", "ResidualBlock", "norm_layer", "pad_to_multiple", "pool2x", "resize_to",
           "residual_stage"]


def norm_layer(kind: str, channels: int) -> nn.Module:
    """The 2-D normalisation ``kind`` (``batch``, ``instance``, ``group`` of 8, ``none``) over ``channels``."""
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "instance":
        return nn.InstanceNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(channels // 8, channels)
    if kind == "none":
        return nn.Identity()
    raise ValueError(f"unknown norm {kind!r}")


class ResidualBlock(nn.Module):
    """Two 3x3 conv+norm+relu, with a strided 1x1 projection on the skip when the shape changes."""

    def __init__(self, cin: int, cout: int, norm: str, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)
        self.norm1 = norm_layer(norm, cout)
        self.norm2 = norm_layer(norm, cout)
        self.downsample: nn.Module | None = None
        if stride != 1 or cin != cout:
            self.norm3 = norm_layer(norm, cout)
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride), self.norm3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.relu(self.norm1(self.conv1(x)))
        y = self.relu(self.norm2(self.conv2(y)))
        if self.downsample is not None:
            x = self.downsample(x)
        return self.relu(x + y)


def residual_stage(cin: int, cout: int, norm: str, stride: int) -> nn.Sequential:
    """Two [`ResidualBlock`][vpp4dc_torch.layers.ResidualBlock]: ``(B, cin, h, w) -> (B, cout, h/stride, w/stride)``."""
    return nn.Sequential(ResidualBlock(cin, cout, norm, stride), ResidualBlock(cout, cout, norm, 1))


class ConvGRU(nn.Module):
    """Convolutional GRU whose gates also receive additive biases from the context encoder."""

    def __init__(self, hidden: int, inp: int, k: int = 3) -> None:
        super().__init__()
        self.convz = nn.Conv2d(hidden + inp, hidden, k, padding=k // 2)
        self.convr = nn.Conv2d(hidden + inp, hidden, k, padding=k // 2)
        self.convq = nn.Conv2d(hidden + inp, hidden, k, padding=k // 2)

    def forward(self, h: torch.Tensor, cz: torch.Tensor, cr: torch.Tensor, cq: torch.Tensor,
                *xs: torch.Tensor) -> torch.Tensor:
        x = torch.cat(xs, dim=1)
        hx = torch.cat([h, x], dim=1)
        z = torch.sigmoid(self.convz(hx) + cz)
        r = torch.sigmoid(self.convr(hx) + cr)
        q = torch.tanh(self.convq(torch.cat([r * h, x], dim=1)) + cq)
        return (1 - z) * h + z * q


class FlowHead(nn.Module):
    """3x3 conv, ReLU, 3x3 conv: ``(B, cin, h, w) -> (B, cout, h, w)`` (RAFT's flow head, IGEV's disparity head)."""

    def __init__(self, cin: int = 128, hidden: int = 256, cout: int = 2) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, hidden, 3, padding=1)
        self.conv2 = nn.Conv2d(hidden, cout, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.relu(self.conv1(x)))


def pool2x(x: torch.Tensor) -> torch.Tensor:
    """3x3 average pool, stride 2: ``(B, C, h, w) -> (B, C, ceil(h/2), ceil(w/2))`` (a finer GRU level to a coarser)."""
    return F.avg_pool2d(x, 3, stride=2, padding=1)


def resize_to(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """Bilinear (``align_corners=True``) resize of ``(B, C, h, w)`` to ``ref``'s ``(h', w')``."""
    return F.interpolate(x, ref.shape[2:], mode="bilinear", align_corners=True)


def pad_to_multiple(x: torch.Tensor, divisor: int, mode: str,
                    min_width: int = 1) -> tuple[torch.Tensor, tuple[int, int, int, int]]:
    """Pad ``(..., H, W)`` so H and W are multiples of ``divisor`` (and W >= ``min_width``),
    split evenly between the two sides, ``mode`` ``"replicate"`` or zeros (any other value).

    Returns the padded tensor and ``(left, right, top, bottom)`` in pixels: the output of a
    network on it is cropped back with ``[top: top + H, left: left + W]``.
    """
    h, w = x.shape[-2:]
    ph, pw = (-h) % divisor, max((-w) % divisor, min_width - w)
    pad = (pw // 2, pw - pw // 2, ph // 2, ph - ph // 2)
    if ph or pw:
        x = F.pad(x, pad, mode="replicate") if mode == "replicate" else F.pad(x, pad, mode="constant", value=0.0)
    return x, pad

