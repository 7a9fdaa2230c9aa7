"""PSMNet (Chang & Chen, "Pyramid Stereo Matching Network", CVPR 2018), stacked-hourglass variant.

A clean-room port written from the paper and from the reference vectors in
``shared/reference/psmnet/`` (see the README there). Module and parameter names follow
the published checkpoint's keys (after stripping DataParallel's ``module.`` prefix), so
the trained KITTI 2015 weights load with ``strict=True``.

Shapes below use ``B`` batch, ``H x W`` the padded input size (multiples of 16, >= 256),
``D = 192`` the maximum disparity; features live at quarter resolution ``H/4 x W/4``
and the cost volume at ``D/4 x H/4 x W/4``.

Conventions reproduced from the reference (all needed to match it within 2e-3 px):

* input: RGB, ``(u8 / 255 - mean) / std`` in float32, in that order (ImageNet mean/std);
* padding with zeros *in the normalised tensor*: rows on the top, columns on the right,
  up to the next multiple of 16 and at least 256 (the 64x64 pyramid pool needs it);
* the pyramid-pooling average pools round down (``AvgPool2d`` without ``ceil_mode``);
* both bilinear (SPP) and trilinear (cost, 48 -> 192 disparities) upsampling use
  ``align_corners=True`` -- the behaviour the weights were trained with (PyTorch < 0.4);
* residual blocks have no ReLU after the addition;
* hourglasses 2 and 3 both use hourglass 1's pre-squeeze map as their skip input;
* the three classifier outputs are summed cumulatively and only the last one is used;
* softmax over ``+cost`` along disparity, then the expectation over ``0..D-1``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import nn

from vpp4dc.errors import InputError
from vpp4dc.matching.matcher import MatcherInfo, check_batch

from .common import image_to_tensor, load_into, load_state_dict, resolve_device

__all__ = ["PSMNet", "PSMNetMatcher", "add_bn_counters", "normalize_and_pad", "normalize_images",
           "IMAGENET_MEAN", "IMAGENET_STD"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
PAD_DIVISOR = 16
MIN_PADDED_SIZE = 256
WEIGHTS_WHERE = "https://github.com/JiaRenChang/PSMNet (README: 'Pretrained Model', KITTI 2015)"


# --------------------------------------------------------------------------------------
# building blocks
# --------------------------------------------------------------------------------------

def conv_bn(cin: int, cout: int, kernel: int, stride: int, pad: int, dilation: int) -> nn.Sequential:
    """2-D conv (no bias) + BatchNorm. A dilated conv pads by its dilation instead of ``pad``.

    ``(B, cin, h, w) -> (B, cout, h/stride, w/stride)``; keys ``0.weight``, ``1.*``.
    """
    padding = dilation if dilation > 1 else pad
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, stride=stride, padding=padding, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
    )


def conv_bn_3d(cin: int, cout: int, kernel: int, stride: int, pad: int) -> nn.Sequential:
    """3-D conv (no bias) + BatchNorm3d: ``(B, cin, d, h, w) -> (B, cout, d/s, h/s, w/s)``."""
    return nn.Sequential(
        nn.Conv3d(cin, cout, kernel, stride=stride, padding=pad, bias=False),
        nn.BatchNorm3d(cout),
    )


class BasicBlock(nn.Module):
    """ResNet basic block as in PSMNet: ``conv-bn-relu, conv-bn``, plus the (projected) input.

    No ReLU after the sum. ``(B, cin, h, w) -> (B, cout, h/stride, w/stride)``.
    """

    def __init__(self, cin: int, cout: int, stride: int, pad: int, dilation: int,
                 downsample: nn.Module | None) -> None:
        super().__init__()
        self.conv1 = nn.Sequential(conv_bn(cin, cout, 3, stride, pad, dilation), nn.ReLU(inplace=True))
        self.conv2 = conv_bn(cout, cout, 3, 1, pad, dilation)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv2(self.conv1(x))
        skip = x if self.downsample is None else self.downsample(x)
        return out + skip


def _res_layer(cin: int, cout: int, blocks: int, stride: int, pad: int, dilation: int) -> nn.Sequential:
    """``blocks`` basic blocks; the first one changes stride/channels (1x1 conv-bn projection)."""
    downsample = None
    if stride != 1 or cin != cout:
        downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout))
    layers = [BasicBlock(cin, cout, stride, pad, dilation, downsample)]
    layers += [BasicBlock(cout, cout, 1, pad, dilation, None) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


def _spp_branch(window: int) -> nn.Sequential:
    """Average pool ``window x window`` (stride = window, rounding down) then 1x1 conv-bn-relu 128 -> 32."""
    return nn.Sequential(
        nn.AvgPool2d((window, window), stride=(window, window)),
        conv_bn(128, 32, 1, 1, 0, 1),
        nn.ReLU(inplace=True),
    )


class FeatureExtraction(nn.Module):
    """CNN + spatial pyramid pooling: ``(B, 3, H, W) -> (B, 32, H/4, W/4)`` matching features."""

    def __init__(self) -> None:
        super().__init__()
        relu = nn.ReLU
        self.firstconv = nn.Sequential(
            conv_bn(3, 32, 3, 2, 1, 1), relu(inplace=True),   # (B, 32, H/2, W/2)
            conv_bn(32, 32, 3, 1, 1, 1), relu(inplace=True),
            conv_bn(32, 32, 3, 1, 1, 1), relu(inplace=True),
        )
        self.layer1 = _res_layer(32, 32, 3, 1, 1, 1)     # (B, 32, H/2, W/2)
        self.layer2 = _res_layer(32, 64, 16, 2, 1, 1)    # (B, 64, H/4, W/4)
        self.layer3 = _res_layer(64, 128, 3, 1, 1, 1)    # (B, 128, H/4, W/4)
        self.layer4 = _res_layer(128, 128, 3, 1, 1, 2)   # (B, 128, H/4, W/4), dilation 2
        self.branch1 = _spp_branch(64)
        self.branch2 = _spp_branch(32)
        self.branch3 = _spp_branch(16)
        self.branch4 = _spp_branch(8)
        self.lastconv = nn.Sequential(
            conv_bn(320, 128, 3, 1, 1, 1), relu(inplace=True),
            nn.Conv2d(128, 32, 1, padding=0, stride=1, bias=False),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W)`` normalised image -> ``(B, 32, H/4, W/4)``."""
        x = self.firstconv(x)
        x = self.layer1(x)
        raw = self.layer2(x)                 # (B, 64, h, w), h = H/4, w = W/4
        x = self.layer3(raw)
        skip = self.layer4(x)                # (B, 128, h, w)
        size = (skip.shape[2], skip.shape[3])
        pooled = [
            F.interpolate(branch(skip), size=size, mode="bilinear", align_corners=True)   # (B, 32, h, w)
            for branch in (self.branch4, self.branch3, self.branch2, self.branch1)
        ]
        feats = torch.cat([raw, skip, *pooled], dim=1)   # (B, 64 + 128 + 4*32 = 320, h, w)
        return self.lastconv(feats)


class Hourglass(nn.Module):
    """3-D encoder-decoder (``(B, 32, d, h, w) -> (B, 32, d, h, w)``) with optional skips.

    ``forward(x, presqu, postsqu)`` returns ``(out, pre, post)``: ``pre`` is the map after the
    first down-sampling (``(B, 64, d/2, h/2, w/2)``), ``post`` the map after the first
    up-sampling (same shape); they feed the next hourglass.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        c2 = channels * 2
        self.conv1 = nn.Sequential(conv_bn_3d(channels, c2, 3, 2, 1), nn.ReLU(inplace=True))
        self.conv2 = conv_bn_3d(c2, c2, 3, 1, 1)
        self.conv3 = nn.Sequential(conv_bn_3d(c2, c2, 3, 2, 1), nn.ReLU(inplace=True))
        self.conv4 = nn.Sequential(conv_bn_3d(c2, c2, 3, 1, 1), nn.ReLU(inplace=True))
        self.conv5 = nn.Sequential(
            nn.ConvTranspose3d(c2, c2, 3, padding=1, output_padding=1, stride=2, bias=False),
            nn.BatchNorm3d(c2),
        )
        self.conv6 = nn.Sequential(
            nn.ConvTranspose3d(c2, channels, 3, padding=1, output_padding=1, stride=2, bias=False),
            nn.BatchNorm3d(channels),
        )

    def forward(self, x: torch.Tensor, presqu: torch.Tensor | None,
                postsqu: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.conv1(x)                                    # (B, 64, d/2, h/2, w/2)
        pre = self.conv2(out)
        pre = F.relu(pre + postsqu) if postsqu is not None else F.relu(pre)
        out = self.conv4(self.conv3(pre))                      # (B, 64, d/4, h/4, w/4)
        up = self.conv5(out)                                   # (B, 64, d/2, h/2, w/2)
        post = F.relu(up + (presqu if presqu is not None else pre))
        out = self.conv6(post)                                 # (B, 32, d, h, w)
        return out, pre, post


def _classifier() -> nn.Sequential:
    """``(B, 32, d, h, w) -> (B, 1, d, h, w)`` matching cost."""
    return nn.Sequential(
        conv_bn_3d(32, 32, 3, 1, 1), nn.ReLU(inplace=True),
        nn.Conv3d(32, 1, 3, padding=1, stride=1, bias=False),
    )


class PSMNet(nn.Module):
    """The stacked-hourglass PSMNet: ``(B, 3, H, W) x 2 -> (B, H, W)`` disparity in 0..D-1.

    ``H`` and ``W`` must be multiples of 16 and at least 256 (see [`normalize_and_pad`][vpp4dc_torch.psmnet.normalize_and_pad]).
    In eval mode only the final (third) prediction is computed and returned.
    """

    def __init__(self, max_disparity: int = 192) -> None:
        super().__init__()
        if max_disparity % 4 != 0 or max_disparity < 4:
            raise InputError(f"psmnet: max_disparity must be a positive multiple of 4, got {max_disparity}")
        self.max_disparity = int(max_disparity)
        self.feature_extraction = FeatureExtraction()
        self.dres0 = nn.Sequential(
            conv_bn_3d(64, 32, 3, 1, 1), nn.ReLU(inplace=True),
            conv_bn_3d(32, 32, 3, 1, 1), nn.ReLU(inplace=True),
        )
        self.dres1 = nn.Sequential(
            conv_bn_3d(32, 32, 3, 1, 1), nn.ReLU(inplace=True),
            conv_bn_3d(32, 32, 3, 1, 1),
        )
        self.dres2 = Hourglass(32)
        self.dres3 = Hourglass(32)
        self.dres4 = Hourglass(32)
        self.classif1 = _classifier()
        self.classif2 = _classifier()
        self.classif3 = _classifier()

    @staticmethod
    def cost_volume(left: torch.Tensor, right: torch.Tensor, levels: int) -> torch.Tensor:
        """Concatenation volume ``(B, 32, h, w) x 2 -> (B, 64, levels, h, w)``.

        Level ``i`` holds left features at column ``x`` and right features at ``x - i``; for
        ``x < i`` both halves stay zero.
        """
        b, c, h, w = left.shape
        cost = left.new_zeros((b, 2 * c, levels, h, w))
        for i in range(levels):
            if i == 0:
                cost[:, :c, 0] = left
                cost[:, c:, 0] = right
            elif i < w:
                cost[:, :c, i, :, i:] = left[:, :, :, i:]
                cost[:, c:, i, :, i:] = right[:, :, :, :-i]
        return cost

    def forward(self, left: torch.Tensor, right: torch.Tensor,
                predictions: list[torch.Tensor] | None = None) -> torch.Tensor:
        """``(B, 3, H, W)`` normalised, padded views -> ``(B, H, W)`` disparity (soft argmin).

        In training mode with a ``predictions`` list, the disparities of the three stacked
        hourglasses (each ``(B, H, W)``) are appended to it, for the official 0.5 / 0.7 / 1.0 loss.
        """
        f_left = self.feature_extraction(left)       # (B, 32, H/4, W/4)
        f_right = self.feature_extraction(right)
        cost = self.cost_volume(f_left, f_right, self.max_disparity // 4)   # (B, 64, D/4, H/4, W/4)

        cost0 = self.dres0(cost)                     # (B, 32, D/4, H/4, W/4)
        cost0 = self.dres1(cost0) + cost0
        out1, pre1, post1 = self.dres2(cost0, None, None)
        out1 = out1 + cost0
        out2, _pre2, post2 = self.dres3(out1, pre1, post1)
        out2 = out2 + cost0
        out3, _pre3, _post3 = self.dres4(out2, pre1, post2)   # skip is hourglass 1's pre-squeeze map
        out3 = out3 + cost0

        cost1 = self.classif1(out1)                  # (B, 1, D/4, H/4, W/4)
        cost2 = self.classif2(out2) + cost1
        cost3 = self.classif3(out3) + cost2
        if self.training and predictions is not None:   # training: all three outputs, as the official code
            predictions.extend(self.regress(c, left.shape[2], left.shape[3]) for c in (cost1, cost2, cost3))
            return predictions[-1]
        return self.regress(cost3, left.shape[2], left.shape[3])

    def regress(self, cost: torch.Tensor, h: int, w: int) -> torch.Tensor:
        """``(B, 1, D/4, H/4, W/4)`` cost -> ``(B, H, W)`` disparity: trilinear upsampling, soft argmin."""
        cost = F.interpolate(cost, size=(self.max_disparity, h, w), mode="trilinear",
                             align_corners=True)    # (B, 1, D, H, W)
        prob = F.softmax(cost.squeeze(1), dim=1)     # (B, D, H, W)
        values = torch.arange(self.max_disparity, dtype=prob.dtype, device=prob.device).view(1, -1, 1, 1)
        return torch.sum(prob * values, dim=1)       # (B, H, W)


# --------------------------------------------------------------------------------------
# preprocessing
# --------------------------------------------------------------------------------------

def padded_size(h: int, w: int) -> tuple[int, int]:
    """The network's input size for an ``h x w`` image: next multiple of 16, at least 256."""
    def up(n: int) -> int:
        return max(MIN_PADDED_SIZE, -(-n // PAD_DIVISOR) * PAD_DIVISOR)
    return up(h), up(w)


def normalize_images(images: torch.Tensor) -> torch.Tensor:
    """PSMNet's input normalisation: ``(B, 3, H, W)`` RGB 0..255 -> ``(u / 255 - mean) / std``
    per channel (ImageNet mean/std, in the tensor's dtype and device).

    The one input preparation of the network: [`normalize_and_pad`][vpp4dc_torch.psmnet.normalize_and_pad] (inference) and
    ``vpp4dc train`` (training crops, already of a valid size) both call it.
    """
    mean = torch.tensor(IMAGENET_MEAN, dtype=images.dtype, device=images.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=images.dtype, device=images.device).view(1, 3, 1, 1)
    return (images / 255.0 - mean) / std


def normalize_and_pad(image: NDArray[Any], device: torch.device | str = "cpu") -> tuple[torch.Tensor, int, int]:
    """``(H, W, C)`` 0..255 image -> ``(1, 3, Hp, Wp)`` normalised, padded tensor, ``top``, ``right``.

    float32 ``(u / 255 - mean) / std`` per channel, in that order (bit-identical to torchvision's
    ``ToTensor`` + ``Normalize``), then zeros (the mean colour) added as ``top`` rows on the top
    and ``right`` columns on the right so ``Hp, Wp`` are multiples of 16 and at least 256.
    """
    x = normalize_images(image_to_tensor(np.asarray(image, dtype=np.float32), device="cpu"))
    h, w = x.shape[2], x.shape[3]
    hp, wp = padded_size(h, w)
    top, right = hp - h, wp - w
    if top or right:
        x = F.pad(x, (0, right, top, 0), mode="constant", value=0.0)   # (left, right, top, bottom)
    return x.to(device), top, right


# --------------------------------------------------------------------------------------
# the matcher
# --------------------------------------------------------------------------------------

def add_bn_counters(model: nn.Module, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Add BatchNorm ``num_batches_tracked`` counters (value 0) that pre-0.4.1 checkpoints lack.

    The counters only matter for training with ``momentum=None``; nothing else is filled in, so
    genuinely missing or unexpected weights are still reported by [`load_into`][vpp4dc_torch.common.load_into].
    """
    out = dict(state)
    for key, value in model.state_dict().items():
        if key.endswith(".num_batches_tracked") and key not in out:
            out[key] = torch.zeros_like(value)
    return out


class PSMNetMatcher:
    """vpp4dc matcher running PSMNet with a trained checkpoint.

    Args:
        weights: local path of the checkpoint (e.g. the official KITTI 2015 ``.tar``); loaded
            with ``torch.load(weights_only=True)`` -- pickles that would run code are refused.
        max_disparity: the network's disparity range ``D`` (192 for the published weights);
            outputs lie in ``[0, D - 1]``.
        device: ``"cpu"``, ``"cuda"`` or None (cuda when available).

    ``info.divisor`` is 1: [`compute`][vpp4dc_torch.psmnet.PSMNetMatcher.compute] pads internally (top/right, to multiples of 16 and at
    least 256, exactly like the reference) and crops the padding off again, so results match the
    reference vectors whatever the pipeline does. Inputs of any size >= 1x1 are accepted.
    """

    def __init__(self, *, weights: str | os.PathLike[str], max_disparity: int = 192,
                 device: str | None = None) -> None:
        self.device = resolve_device(device)
        state = load_state_dict(weights, network="psmnet", where=WEIGHTS_WHERE)
        model = PSMNet(int(max_disparity))
        state = add_bn_counters(model, state)
        load_into(model, state, network="psmnet", source=str(weights))
        self.model = model.to(self.device).eval()
        self._info = MatcherInfo(
            name="psmnet",
            description="PSMNet (Chang & Chen 2018), stacked hourglass, soft-argmin disparity",
            max_disparity=float(model.max_disparity - 1),
            divisor=1,
            uses_context=False,
            needs_gpu=False,
        )

    @property
    def info(self) -> MatcherInfo:
        """Name ``psmnet``; max disparity ``D - 1``; divisor 1 (pads internally); CPU or GPU."""
        return self._info

    def preprocess(self, image: NDArray[Any]) -> tuple[torch.Tensor, int, int]:
        """See [`normalize_and_pad`][vpp4dc_torch.psmnet.normalize_and_pad]; returns the tensor on the matcher's device."""
        return normalize_and_pad(image, device=self.device)

    def compute(self, left: NDArray[np.float32], right: NDArray[np.float32], *,
                context: NDArray[np.float32] | None = None,
                hints: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
        """``(H, W, C)`` float 0..255 views -> ``(H, W)`` float32 disparity of ``left`` (>= 0).

        ``context`` and ``hints`` are ignored. Gray (C = 1) inputs are replicated to three channels.
        """
        return self.compute_batch([left], [right])[0]

    def compute_batch(self, lefts: Sequence[NDArray[np.float32]], rights: Sequence[NDArray[np.float32]],
                      *, contexts: Sequence[NDArray[np.float32]] | None = None,
                      hints: Sequence[NDArray[np.float32]] | None = None) -> list[NDArray[np.float32]]:
        """[`compute`][vpp4dc_torch.psmnet.PSMNetMatcher.compute] for several frames of one size in one forward pass (``contexts``, ``hints`` ignored)."""
        h, w = check_batch("psmnet", lefts, rights, None)
        prepared_l = [self.preprocess(np.asarray(x)) for x in lefts]
        prepared_r = [self.preprocess(np.asarray(x)) for x in rights]
        top = prepared_l[0][1]
        x_left = torch.cat([p[0] for p in prepared_l])
        x_right = torch.cat([p[0] for p in prepared_r])
        with torch.inference_mode():
            disp = self.model(x_left, x_right)       # (N, Hp, Wp)
        out = []
        for i in range(len(lefts)):
            d = disp[i, top:top + h, :w].detach().to("cpu").numpy().astype(np.float32, copy=True)
            out.append(np.maximum(d, 0.0, out=d))   # soft argmin is >= 0; guards against -0.0/rounding
        return out
