"""IGEV-Stereo (Xu, Wang, Li, Yang & Zhou, CVPR 2023) as a vpp4dc matcher, written from the paper.

The network (default configuration): a MobileNetV2-100 backbone with a U-Net style decoder gives
multi-scale features of the left view (1/4 ... 1/32); a small stem of instance-normalised convs
adds fine 1/4 (and 1/2) detail. From the 1/4 features of both views, a group-wise correlation
volume (8 groups, max_disp/4 = 48 planes) is built, filtered by a lightweight 3-D hourglass whose
stages are gated by the left features (channel "feature attention"), giving the *geometry
encoding volume* (GEV). A soft-argmin over the GEV gives the initial disparity. A RAFT-like
3-level ConvGRU (context from a batch-norm encoder of the left view) then refines the disparity:
each iteration samples 9 taps of the GEV around ``d`` and 9 taps of the all-pairs correlation
around ``x - d``, at two pooled levels (162 channels), encodes them with ``d`` and predicts an
update. The final low-resolution disparity is upsampled 4x by a learned 3x3 convex combination
whose weights come from the GRU state and the 1/2-resolution stem features.

Module names follow the published checkpoints' state-dict keys (the ``feature.*`` names follow
timm 0.5.4's ``mobilenetv2_100``, whose blocks are written here without timm), so those load
unchanged. Disparity is positive: a left pixel at ``x`` matches the right pixel at ``x - d``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import nn

from vpp4dc.errors import InputError
from vpp4dc.matching.matcher import MatcherInfo, check_batch

from .common import image_to_tensor, load_into, load_state_dict, resolve_device
from .layers import ConvGRU, FlowHead, ResidualBlock, pad_to_multiple, pool2x, resize_to, residual_stage

WEIGHTS_WHERE = "https://github.com/gangweiX/IGEV (IGEV-Stereo sceneflow.pth / kitti15.pth / middlebury.pth)"

CONFIG: dict[str, Any] = dict(hidden_dims=(128, 128, 128), corr_levels=2, corr_radius=4, n_downsample=2,
                              n_gru_layers=3, max_disp=192)


# --------------------------------------------------------------------------- basic convs

class BasicConv(nn.Module):
    """conv (no bias) -> BatchNorm -> LeakyReLU(0.01); 2-D or 3-D, conv or transposed conv.
    The norm layer always exists (it is in the checkpoints) even when ``bn=False`` skips it."""

    def __init__(self, cin: int, cout: int, deconv: bool = False, is_3d: bool = False, bn: bool = True,
                 relu: bool = True, **kwargs: Any) -> None:
        super().__init__()
        self.use_bn, self.relu = bn, relu
        if is_3d:
            self.conv: nn.Module = (nn.ConvTranspose3d if deconv else nn.Conv3d)(cin, cout, bias=False, **kwargs)
            self.bn: nn.Module = nn.BatchNorm3d(cout)
        else:
            self.conv = (nn.ConvTranspose2d if deconv else nn.Conv2d)(cin, cout, bias=False, **kwargs)
            self.bn = nn.BatchNorm2d(cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        if self.use_bn:
            x = self.bn(x)
        if self.relu:
            x = F.leaky_relu(x, 0.01)
        return x


class BasicConv_IN(nn.Module):  # noqa: N801  (checkpoint-facing class name)
    """conv (no bias) -> InstanceNorm (no affine, no running stats) -> LeakyReLU(0.01)."""

    def __init__(self, cin: int, cout: int, deconv: bool = False, is_3d: bool = False, IN: bool = True,  # noqa: N803
                 relu: bool = True, **kwargs: Any) -> None:
        super().__init__()
        self.use_in, self.relu = IN, relu
        if is_3d:
            self.conv: nn.Module = (nn.ConvTranspose3d if deconv else nn.Conv3d)(cin, cout, bias=False, **kwargs)
            self.IN: nn.Module = nn.InstanceNorm3d(cout)
        else:
            self.conv = (nn.ConvTranspose2d if deconv else nn.Conv2d)(cin, cout, bias=False, **kwargs)
            self.IN = nn.InstanceNorm2d(cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        if self.use_in:
            x = self.IN(x)
        if self.relu:
            x = F.leaky_relu(x, 0.01)
        return x


class _Up2x(nn.Module):
    """2x up (4x4 transposed conv, stride 2) then concat with the skip and a 3x3 conv (2*cout out)."""

    conv_cls: type[nn.Module] = BasicConv

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.conv1 = self.conv_cls(cin, cout, True, False, True, True, kernel_size=4, stride=2, padding=1)
        self.conv2 = self.conv_cls(cout * 2, cout * 2, False, False, True, True, kernel_size=3, stride=1, padding=1)

    def forward(self, x: torch.Tensor, rem: torch.Tensor) -> torch.Tensor:
        x = self.conv1(x)
        if x.shape != rem.shape:
            x = F.interpolate(x, size=(rem.shape[-2], rem.shape[-1]), mode="nearest")
        return self.conv2(torch.cat((x, rem), 1))


class Conv2x(_Up2x):
    conv_cls = BasicConv


class Conv2x_IN(_Up2x):  # noqa: N801
    conv_cls = BasicConv_IN


# --------------------------------------------------------------------------- MobileNetV2 backbone

class DepthwiseSeparableConv(nn.Module):
    """timm's ``ds`` block: 3x3 depthwise + BN + ReLU6, 1x1 pointwise + BN (no activation)."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.conv_dw = nn.Conv2d(cin, cin, 3, stride=stride, padding=1, groups=cin, bias=False)
        self.bn1 = nn.BatchNorm2d(cin)
        self.act1 = nn.ReLU6(inplace=True)
        self.conv_pw = nn.Conv2d(cin, cout, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.has_residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.bn2(self.conv_pw(self.act1(self.bn1(self.conv_dw(x)))))
        return y + x if self.has_residual else y


class InvertedResidual(nn.Module):
    """timm's ``ir`` block: 1x1 expand + BN + ReLU6, 3x3 depthwise + BN + ReLU6, 1x1 project + BN,
    identity skip when the shape is kept."""

    def __init__(self, cin: int, cout: int, stride: int = 1, expand: int = 6) -> None:
        super().__init__()
        mid = cin * expand
        self.conv_pw = nn.Conv2d(cin, mid, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(mid)
        self.act1 = nn.ReLU6(inplace=True)
        self.conv_dw = nn.Conv2d(mid, mid, 3, stride=stride, padding=1, groups=mid, bias=False)
        self.bn2 = nn.BatchNorm2d(mid)
        self.act2 = nn.ReLU6(inplace=True)
        self.conv_pwl = nn.Conv2d(mid, cout, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(cout)
        self.has_residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.act1(self.bn1(self.conv_pw(x)))
        y = self.act2(self.bn2(self.conv_dw(y)))
        y = self.bn3(self.conv_pwl(y))
        return y + x if self.has_residual else y


def _ir_stage(cin: int, cout: int, repeats: int, stride: int) -> nn.Sequential:
    return nn.Sequential(*[InvertedResidual(cin if i == 0 else cout, cout, stride if i == 0 else 1)
                           for i in range(repeats)])


class Feature(nn.Module):
    """MobileNetV2-100 (first six stages) + decoder: returns left features at 1/4 (48 ch),
    1/8 (64), 1/16 (192) and 1/32 (160)."""

    def __init__(self) -> None:
        super().__init__()
        self.conv_stem = nn.Conv2d(3, 32, 3, stride=2, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(32)
        self.act1 = nn.ReLU6(inplace=True)
        self.block0 = nn.Sequential(nn.Sequential(DepthwiseSeparableConv(32, 16)))           # 1/2, 16
        self.block1 = nn.Sequential(_ir_stage(16, 24, 2, 2))                                 # 1/4, 24
        self.block2 = nn.Sequential(_ir_stage(24, 32, 3, 2))                                 # 1/8, 32
        self.block3 = nn.Sequential(_ir_stage(32, 64, 4, 2), _ir_stage(64, 96, 3, 1))        # 1/16, 96
        self.block4 = nn.Sequential(_ir_stage(96, 160, 3, 2))                                # 1/32, 160
        self.deconv32_16 = Conv2x_IN(160, 96)
        self.deconv16_8 = Conv2x_IN(96 * 2, 32)
        self.deconv8_4 = Conv2x_IN(32 * 2, 24)
        self.conv4 = BasicConv_IN(24 * 2, 24 * 2, kernel_size=3, stride=1, padding=1)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.act1(self.bn1(self.conv_stem(x)))
        x2 = self.block0(x)
        x4 = self.block1(x2)
        x8 = self.block2(x4)
        x16 = self.block3(x8)
        x32 = self.block4(x16)
        x16 = self.deconv32_16(x32, x16)
        x8 = self.deconv16_8(x16, x8)
        x4 = self.conv4(self.deconv8_4(x8, x4))
        return [x4, x8, x16, x32]


# --------------------------------------------------------------------------- cost volume + aggregation

class FeatureAtt(nn.Module):
    """Gate a cost volume's channels with sigmoid(1x1 convs of the image features), same for all planes."""

    def __init__(self, cv_chan: int, feat_chan: int) -> None:
        super().__init__()
        self.feat_att = nn.Sequential(BasicConv(feat_chan, feat_chan // 2, kernel_size=1, stride=1, padding=0),
                                      nn.Conv2d(feat_chan // 2, cv_chan, 1))

    def forward(self, cv: torch.Tensor, feat: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.feat_att(feat).unsqueeze(2)) * cv


def _c3(cin: int, cout: int, k: int = 3, stride: int = 1) -> BasicConv:
    return BasicConv(cin, cout, is_3d=True, kernel_size=k, stride=stride, padding=k // 2)


def _up3(cin: int, cout: int, bn: bool = True, relu: bool = True) -> BasicConv:
    return BasicConv(cin, cout, deconv=True, is_3d=True, bn=bn, relu=relu, kernel_size=(4, 4, 4),
                     padding=(1, 1, 1), stride=(2, 2, 2))


class Hourglass(nn.Module):
    """3-D encoder-decoder over (disparity, H, W), three strided levels, feature-gated at each."""

    def __init__(self, c: int) -> None:
        super().__init__()
        self.conv1 = nn.Sequential(_c3(c, 2 * c, stride=2), _c3(2 * c, 2 * c))
        self.conv2 = nn.Sequential(_c3(2 * c, 4 * c, stride=2), _c3(4 * c, 4 * c))
        self.conv3 = nn.Sequential(_c3(4 * c, 6 * c, stride=2), _c3(6 * c, 6 * c))
        self.conv3_up = _up3(6 * c, 4 * c)
        self.conv2_up = _up3(4 * c, 2 * c)
        self.conv1_up = _up3(2 * c, 8, bn=False, relu=False)
        self.agg_0 = nn.Sequential(_c3(8 * c, 4 * c, k=1), _c3(4 * c, 4 * c), _c3(4 * c, 4 * c))
        self.agg_1 = nn.Sequential(_c3(4 * c, 2 * c, k=1), _c3(2 * c, 2 * c), _c3(2 * c, 2 * c))
        self.feature_att_8 = FeatureAtt(2 * c, 64)
        self.feature_att_16 = FeatureAtt(4 * c, 192)
        self.feature_att_32 = FeatureAtt(6 * c, 160)
        self.feature_att_up_16 = FeatureAtt(4 * c, 192)
        self.feature_att_up_8 = FeatureAtt(2 * c, 64)

    def forward(self, x: torch.Tensor, features: list[torch.Tensor]) -> torch.Tensor:
        c1 = self.feature_att_8(self.conv1(x), features[1])
        c2 = self.feature_att_16(self.conv2(c1), features[2])
        c3 = self.feature_att_32(self.conv3(c2), features[3])
        c2 = self.agg_0(torch.cat((self.conv3_up(c3), c2), dim=1))
        c2 = self.feature_att_up_16(c2, features[2])
        c1 = self.agg_1(torch.cat((self.conv2_up(c2), c1), dim=1))
        c1 = self.feature_att_up_8(c1, features[1])
        return self.conv1_up(c1)


def groupwise_volume(left: torch.Tensor, right: torch.Tensor, planes: int, groups: int) -> torch.Tensor:
    """(B, G, D, H, W): per channel group, the mean of left(x) * right(x - d); zeros where x < d
    (all planes d >= W are zero). Built functionally (shifted copies of a zero-padded right
    view, stacked), so the traced graph has no in-place index writes and any width works."""
    b, c, h, w = left.shape
    padded = F.pad(right, (planes, 0))  # padded[..., planes + x] = right[..., x]; zeros for x < 0
    out = []
    for d in range(planes):
        shifted = padded[..., planes - d: planes - d + w]
        out.append((left * shifted).view(b, groups, c // groups, h, w).mean(dim=2))
    return torch.stack(out, dim=2)


def _grid_sample_rows(vol: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Linear interpolation of (N, C, 1, W) at pixel positions x (N, 1, K, 1), zeros outside."""
    # max(.., 1): a level one column wide is read at that column (the official code divides by 0)
    grid = torch.cat([2 * x / max(vol.shape[-1] - 1, 1) - 1, torch.zeros_like(x)], dim=-1)
    return F.grid_sample(vol, grid, align_corners=True)


class CombinedGeoEncodingVolume:
    """Lookup in the GEV (at ``d``) and the all-pairs correlation (at ``x - d``), two pooled levels."""

    def __init__(self, fmap1: torch.Tensor, fmap2: torch.Tensor, geo: torch.Tensor, num_levels: int = 2,
                 radius: int = 4) -> None:
        self.num_levels, self.radius = num_levels, radius
        b, c, d, h, w = geo.shape
        corr = torch.einsum("aijk,aijh->ajkh", fmap1, fmap2)  # (B, H, W1, W2), not scaled
        geo = geo.permute(0, 3, 4, 1, 2).reshape(b * h * w, c, 1, d)
        corr = corr.reshape(b * h * w, 1, 1, fmap2.shape[-1])
        self.geo_pyramid, self.corr_pyramid = [geo], [corr]
        for _ in range(num_levels - 1):
            geo = F.avg_pool2d(geo, [1, 2], stride=[1, 2])
            self.geo_pyramid.append(geo)
        for _ in range(num_levels - 1):
            corr = F.avg_pool2d(corr, [1, 2], stride=[1, 2])
            self.corr_pyramid.append(corr)

    def __call__(self, disp: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
        r = self.radius
        b, _, h, w = disp.shape
        dx = torch.linspace(-r, r, 2 * r + 1).view(1, 1, 2 * r + 1, 1).to(disp.device)
        d = disp.reshape(b * h * w, 1, 1, 1)
        x = coords.reshape(b * h * w, 1, 1, 1)
        out = []
        for i in range(self.num_levels):
            g = _grid_sample_rows(self.geo_pyramid[i], dx + d / 2 ** i)
            out.append(g.view(b, h, w, -1))
            cr = _grid_sample_rows(self.corr_pyramid[i], x / 2 ** i - d / 2 ** i + dx)
            out.append(cr.view(b, h, w, -1))
        return torch.cat(out, dim=-1).permute(0, 3, 1, 2).contiguous().float()


# --------------------------------------------------------------------------- context + update

class MultiBasicEncoder(nn.Module):
    """RAFT-Stereo's context encoder (batch norm), heads named ``outputs04/08/16`` by resolution."""

    def __init__(self, dims: tuple[int, int, int], downsample: int = 2) -> None:
        super().__init__()
        norm = "batch"
        self.conv1 = nn.Conv2d(3, 64, 7, stride=1 + (downsample > 2), padding=3)
        self.norm1 = nn.BatchNorm2d(64)
        self.relu1 = nn.ReLU(inplace=True)
        self.layer1 = residual_stage(64, 64, norm, 1)
        self.layer2 = residual_stage(64, 96, norm, 1 + (downsample > 1))
        self.layer3 = residual_stage(96, 128, norm, 1 + (downsample > 0))
        self.layer4 = residual_stage(128, 128, norm, 2)
        self.layer5 = residual_stage(128, 128, norm, 2)
        self.outputs04 = nn.ModuleList(
            [nn.Sequential(ResidualBlock(128, 128, norm, 1), nn.Conv2d(128, dims[2], 3, padding=1)) for _ in range(2)])
        self.outputs08 = nn.ModuleList(
            [nn.Sequential(ResidualBlock(128, 128, norm, 1), nn.Conv2d(128, dims[1], 3, padding=1)) for _ in range(2)])
        self.outputs16 = nn.ModuleList([nn.Conv2d(128, dims[0], 3, padding=1) for _ in range(2)])

    def forward(self, x: torch.Tensor) -> list[list[torch.Tensor]]:
        x = self.layer3(self.layer2(self.layer1(self.relu1(self.norm1(self.conv1(x))))))
        out = [[f(x) for f in self.outputs04]]
        x = self.layer4(x)
        out.append([f(x) for f in self.outputs08])
        x = self.layer5(x)
        out.append([f(x) for f in self.outputs16])
        return out


class BasicMotionEncoder(nn.Module):
    """Encodes the 162 geometry samples and the current disparity into 128 channels (127 + d)."""

    def __init__(self, geo_channels: int) -> None:
        super().__init__()
        self.convc1 = nn.Conv2d(geo_channels, 64, 1, padding=0)
        self.convc2 = nn.Conv2d(64, 64, 3, padding=1)
        self.convd1 = nn.Conv2d(1, 64, 7, padding=3)
        self.convd2 = nn.Conv2d(64, 64, 3, padding=1)
        self.conv = nn.Conv2d(128, 128 - 1, 3, padding=1)

    def forward(self, disp: torch.Tensor, geo: torch.Tensor) -> torch.Tensor:
        c = F.relu(self.convc2(F.relu(self.convc1(geo))))
        d = F.relu(self.convd2(F.relu(self.convd1(disp))))
        return torch.cat([F.relu(self.conv(torch.cat([c, d], dim=1))), disp], dim=1)


class BasicMultiUpdateBlock(nn.Module):
    """Three ConvGRUs (1/4, 1/8, 1/16 of the input), updated coarse to fine, each fed its
    neighbours (finer pooled 2x, coarser resized); the finest also gets the motion features."""

    def __init__(self, hidden_dims: tuple[int, int, int], geo_channels: int) -> None:
        super().__init__()
        self.encoder = BasicMotionEncoder(geo_channels)
        self.gru04 = ConvGRU(hidden_dims[2], 128 + hidden_dims[1])
        self.gru08 = ConvGRU(hidden_dims[1], hidden_dims[0] + hidden_dims[2])
        self.gru16 = ConvGRU(hidden_dims[0], hidden_dims[1])
        self.disp_head = FlowHead(hidden_dims[2], 256, 1)  # the same head, one output channel
        self.mask_feat_4 = nn.Sequential(nn.Conv2d(hidden_dims[2], 32, 3, padding=1), nn.ReLU(inplace=True))

    def forward(self, net: list[torch.Tensor], inp: list[list[torch.Tensor]], geo: torch.Tensor,
                disp: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
        net = list(net)
        net[2] = self.gru16(net[2], *inp[2], pool2x(net[1]))
        net[1] = self.gru08(net[1], *inp[1], pool2x(net[0]), resize_to(net[2], net[1]))
        motion = self.encoder(disp, geo)
        net[0] = self.gru04(net[0], *inp[0], motion, resize_to(net[1], net[0]))
        return net, self.mask_feat_4(net[0]), self.disp_head(net[0])


def context_upsample(disp_low: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """4x upsampling: each full-res pixel is a ``weights``-combination of its low-res pixel's 3x3
    neighbourhood (zeros outside). disp_low (B,1,h,w), weights (B,9,4h,4w) -> (B,4h,4w)."""
    b, c, h, w = disp_low.shape
    nb = F.unfold(disp_low.reshape(b, c, h, w), 3, 1, 1).reshape(b, -1, h, w)
    nb = F.interpolate(nb, (h * 4, w * 4), mode="nearest").reshape(b, 9, h * 4, w * 4)
    return (nb * weights).sum(1)


# --------------------------------------------------------------------------- the network

class IGEVStereo(nn.Module):
    """The network. ``forward`` takes 1x3xHxW images in 0..255 (H, W multiples of 32) and returns
    the full-resolution disparity (1x1xHxW) of the last iteration, like the official test mode."""

    def __init__(self) -> None:
        super().__init__()
        cfg = CONFIG
        hd = tuple(cfg["hidden_dims"])
        self.max_disp = cfg["max_disp"]
        self.corr_levels, self.corr_radius = cfg["corr_levels"], cfg["corr_radius"]
        self.cnet = MultiBasicEncoder(hd, cfg["n_downsample"])  # type: ignore[arg-type]
        geo_channels = self.corr_levels * (2 * self.corr_radius + 1) * (8 + 1)
        self.update_block = BasicMultiUpdateBlock(hd, geo_channels)  # type: ignore[arg-type]
        self.context_zqr_convs = nn.ModuleList([nn.Conv2d(hd[i], hd[i] * 3, 3, padding=1) for i in range(3)])
        self.feature = Feature()
        self.stem_2 = nn.Sequential(BasicConv_IN(3, 32, kernel_size=3, stride=2, padding=1),
                                    nn.Conv2d(32, 32, 3, 1, 1, bias=False), nn.InstanceNorm2d(32), nn.ReLU())
        self.stem_4 = nn.Sequential(BasicConv_IN(32, 48, kernel_size=3, stride=2, padding=1),
                                    nn.Conv2d(48, 48, 3, 1, 1, bias=False), nn.InstanceNorm2d(48), nn.ReLU())
        # spx, spx_2, spx_4: the training-time upsampler of the initial disparity (unused at test time)
        self.spx = nn.Sequential(nn.ConvTranspose2d(2 * 32, 9, kernel_size=4, stride=2, padding=1))
        self.spx_2 = Conv2x_IN(24, 32)
        self.spx_4 = nn.Sequential(BasicConv_IN(96, 24, kernel_size=3, stride=1, padding=1),
                                   nn.Conv2d(24, 24, 3, 1, 1, bias=False), nn.InstanceNorm2d(24), nn.ReLU())
        self.spx_2_gru = Conv2x(32, 32)
        self.spx_gru = nn.Sequential(nn.ConvTranspose2d(2 * 32, 9, kernel_size=4, stride=2, padding=1))
        self.conv = BasicConv_IN(96, 96, kernel_size=3, padding=1, stride=1)
        self.desc = nn.Conv2d(96, 96, kernel_size=1, padding=0, stride=1)
        self.corr_stem = BasicConv(8, 8, is_3d=True, kernel_size=3, stride=1, padding=1)
        self.corr_feature_att = FeatureAtt(8, 96)
        self.cost_agg = Hourglass(8)
        self.classifier = nn.Conv3d(8, 1, 3, 1, 1, bias=False)

    def upsample_disp(self, disp: torch.Tensor, mask_feat_4: torch.Tensor, stem_2x: torch.Tensor) -> torch.Tensor:
        w = F.softmax(self.spx_gru(self.spx_2_gru(mask_feat_4, stem_2x)), 1)
        return context_upsample(disp * 4.0, w).unsqueeze(1)

    def forward(self, left: torch.Tensor, right: torch.Tensor, iters: int = 12,
                record: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        """``record``, when given, receives the intermediates named as in the reference vectors
        (``feature_left_0..3``, ``stem_2_left``, ``stem_4_left``, ``desc_left/right``,
        ``classifier``, ``cnet_outputsXX_j``, ``init_disp``, ``geo_feat_iter0``, ``disp_low``)."""
        image1 = (2 * (left / 255.0) - 1.0).contiguous()
        image2 = (2 * (right / 255.0) - 1.0).contiguous()
        feat_l = self.feature(image1)
        feat_r = self.feature(image2)
        stem_2x = self.stem_2(image1)
        stem_4x = self.stem_4(stem_2x)
        stem_4y = self.stem_4(self.stem_2(image2))
        if record is not None:
            for i, f in enumerate(feat_l):
                record[f"feature_left_{i}"] = f.clone()
            record["stem_2_left"], record["stem_4_left"] = stem_2x.clone(), stem_4x.clone()
        feat_l[0] = torch.cat((feat_l[0], stem_4x), 1)
        feat_r[0] = torch.cat((feat_r[0], stem_4y), 1)

        match_left = self.desc(self.conv(feat_l[0]))
        match_right = self.desc(self.conv(feat_r[0]))
        vol = groupwise_volume(match_left, match_right, self.max_disp // 4, 8)
        vol = self.corr_feature_att(self.corr_stem(vol), feat_l[0])
        geo = self.cost_agg(vol, feat_l)
        logits = self.classifier(geo)
        prob = F.softmax(logits.squeeze(1), dim=1)
        planes = torch.arange(0, self.max_disp // 4, dtype=prob.dtype, device=prob.device).view(1, -1, 1, 1)
        init_disp = torch.sum(prob * planes, 1, keepdim=True)
        if record is not None:
            record["desc_left"], record["desc_right"] = match_left.clone(), match_right.clone()
            record["classifier"] = logits.clone()
            record["init_disp"] = init_disp.clone()

        cnet_out = self.cnet(image1)
        if record is not None:
            for lvl, name in zip(cnet_out, ("04", "08", "16")):
                record[f"cnet_outputs{name}_0"], record[f"cnet_outputs{name}_1"] = lvl[0].clone(), lvl[1].clone()
        net = [torch.tanh(lvl[0]) for lvl in cnet_out]
        inp = [list(conv(torch.relu(lvl[1])).split(cast(nn.Conv2d, conv).out_channels // 3, dim=1))
               for lvl, conv in zip(cnet_out, self.context_zqr_convs)]

        geo_fn = CombinedGeoEncodingVolume(match_left.float(), match_right.float(), geo.float(),
                                           num_levels=self.corr_levels, radius=self.corr_radius)
        b, _, h, w = match_left.shape
        coords = torch.arange(w).float().to(match_left.device).reshape(1, 1, w, 1).repeat(b, h, 1, 1)
        disp = init_disp
        mask_feat = net[0]
        for itr in range(iters):
            geo_feat = geo_fn(disp, coords)
            if record is not None and itr == 0:
                record["geo_feat_iter0"] = geo_feat.clone()
            net, mask_feat, delta = self.update_block(net, inp, geo_feat, disp)
            disp = disp + delta
        if record is not None:
            record["disp_low"] = disp.clone()
        return self.upsample_disp(disp, mask_feat, stem_2x)


class IGEVStereoExport(nn.Module):
    """The network as a plain module for graph export: ``(left, right)``, each (N, 3, H, W)
    float32 RGB 0..255 with H, W multiples of 32, -> (N, 1, H, W) disparity in pixels."""

    def __init__(self, net: IGEVStereo, iters: int) -> None:
        super().__init__()
        self.net = net
        self.iters = iters

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        return self.net(left, right, iters=self.iters)


class IGEVStereoMatcher:
    """vpp4dc matcher running IGEV-Stereo (default configuration, max_disp 192).

    Args:
        weights: local checkpoint (official IGEV-Stereo ``.pth``; DataParallel keys ok; fp16 ok).
        iters: GRU iterations (the official demo uses 32 on real data; 12 by default here).
        device: ``"cpu"``, ``"cuda"`` or None (CUDA when available).

    Inputs of any size are padded (split evenly, replicate, as the official demo's padder) to
    multiples of 32 and the output cropped back. Negative disparities become NaN.
    """

    divisor = 32

    def __init__(self, *, weights: str, iters: int = 12, device: str | None = None) -> None:
        if isinstance(iters, bool) or not isinstance(iters, (int, np.integer)) or iters < 1:
            raise InputError(f"igev-stereo: iters must be an integer >= 1, got {iters!r}")
        self.device = resolve_device(device)
        self.model = IGEVStereo()
        state = load_state_dict(weights, network="igev-stereo", where=WEIGHTS_WHERE)
        state = {k: (v.float() if v.is_floating_point() else v) for k, v in state.items()}
        load_into(self.model, state, network="igev-stereo", source=str(weights))
        self.model.eval().to(self.device)
        self.iters = int(iters)
        self._info = MatcherInfo(
            name="igev-stereo", description=f"IGEV-Stereo (Xu et al. 2023, {self.iters} iters)",
            max_disparity=None, divisor=self.divisor, uses_context=False,
        )

    @property
    def info(self) -> MatcherInfo:
        return self._info

    def export_module(self, iters: int | None = None) -> nn.Module:
        """[`IGEVStereoExport`][vpp4dc_torch.igev_stereo.IGEVStereoExport] of this matcher (``iters`` unrolled; default: the matcher's)."""
        return IGEVStereoExport(self.model, self.iters if iters is None else int(iters)).eval()

    def export_description(self) -> dict[str, Any]:
        """What [`vpp4dc.matching.model_description`][vpp4dc.matching.model_description] needs to know of the exported module."""
        return dict(name="igev-stereo", context=None, divisor=self.divisor, pad_mode="replicate")

    @torch.no_grad()
    def run(self, left: torch.Tensor, right: torch.Tensor, iters: int | None = None,
            record: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        """Raw network on 1x3xHxW 0..255 tensors (sizes multiple of 32): 1x1xHxW disparity."""
        return self.model(left.to(self.device), right.to(self.device),
                          iters=self.iters if iters is None else iters, record=record)

    def compute(self, left: NDArray[np.float32], right: NDArray[np.float32], *,
                context: NDArray[np.float32] | None = None,
                hints: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
        """``(H, W, C)`` float32 0..255 views -> ``(H, W)`` float32 disparity in pixels (NaN where
        negative); ``context`` and ``hints`` are ignored (``info.uses_context/uses_hints`` are False)."""
        return self.compute_batch([left], [right])[0]

    def compute_batch(self, lefts: Sequence[NDArray[np.float32]], rights: Sequence[NDArray[np.float32]],
                      *, contexts: Sequence[NDArray[np.float32]] | None = None,
                      hints: Sequence[NDArray[np.float32]] | None = None) -> list[NDArray[np.float32]]:
        """[`compute`][vpp4dc_torch.igev_stereo.IGEVStereoMatcher.compute] for several frames of one size in one forward pass (``contexts``, ``hints`` ignored)."""
        h, w = check_batch("igev-stereo", lefts, rights, None)
        lt, pad = pad_to_multiple(torch.cat([image_to_tensor(x) for x in lefts]), self.divisor, "replicate")
        rt, _ = pad_to_multiple(torch.cat([image_to_tensor(x) for x in rights]), self.divisor, "replicate")
        up = self.run(lt, rt)
        out = []
        for i in range(len(lefts)):
            disp = up[i, 0, pad[2]: pad[2] + h, pad[0]: pad[0] + w].float().cpu().numpy()
            disp = np.ascontiguousarray(disp, dtype=np.float32)
            disp[~(disp >= 0)] = np.nan
            out.append(disp)
        return out
