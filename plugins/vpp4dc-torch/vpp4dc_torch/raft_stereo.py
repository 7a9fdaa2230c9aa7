"""RAFT-Stereo (Lipson, Teed & Deng, 3DV 2021) as a vpp4dc matcher, written from the paper.

The network: a feature encoder (instance norm) turns both views into 256-channel features at
1/2**n_downsample resolution; their dot products along each row form a 1-D correlation volume,
pooled along the disparity axis into a 4-level pyramid. A context encoder (batch norm) on the
left view (or, in the vppdc variant, on the real RGB ``context``) initialises a multi-level
ConvGRU (1/4, 1/8, 1/16 of the feature resolution's scale chain) and supplies per-level
gate biases. Each iteration looks up 9 correlation samples per level around the current match,
encodes them with the current flow, updates the GRUs (coarse to fine) and adds a predicted
flow step. The final low-resolution flow is convex-upsampled with a predicted mask.

Module names follow the published checkpoints' state-dict keys, so those load unchanged.
Flow is ``x_right - x_left``, i.e. *negative* disparity; [`RAFTStereoMatcher`][vpp4dc_torch.raft_stereo.RAFTStereoMatcher] returns
``-flow``.

Configs: ``"default"`` (3 GRU levels, separate feature encoder, n_downsample 2) and
``"realtime"`` (shared backbone, n_downsample 3, 2 GRU levels, slow-fast GRU schedule).
``context_variant=True`` is the vppdc variant (default config; the context encoder reads the RGB
context while the feature encoder reads the virtual-pattern pair; images in 0..1, optionally
mapped to [-1, 1] with ``normalize=True``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import nn

from vpp4dc.errors import InputError
from vpp4dc.matching.matcher import MatcherInfo, check_batch

from .common import image_to_tensor, load_into, load_state_dict, resolve_device
from .layers import ConvGRU, FlowHead, ResidualBlock, norm_layer, pad_to_multiple, pool2x, resize_to, residual_stage

WEIGHTS_WHERE = "https://github.com/princeton-vl/RAFT-Stereo (raftstereo-*.pth) and https://github.com/bartn8/vppdc"

CONFIGS: dict[str, dict[str, Any]] = {
    "default": dict(hidden_dims=(128, 128, 128), shared_backbone=False, corr_levels=4, corr_radius=4,
                    n_downsample=2, context_norm="batch", slow_fast_gru=False, n_gru_layers=3),
    "realtime": dict(hidden_dims=(128, 128, 128), shared_backbone=True, corr_levels=4, corr_radius=4,
                     n_downsample=3, context_norm="batch", slow_fast_gru=True, n_gru_layers=2),
    # for training from scratch (vpp4dc train): the default layout, narrower (encoder stages
    # ``encoder_dims``, feature channels ``fnet_dim``, motion features ``motion_dim``, flow / mask
    # head width ``head_dim``; absent keys take the published sizes 64/96/128, 256, 128, 256)
    "small": dict(hidden_dims=(64, 64, 64), shared_backbone=False, corr_levels=4, corr_radius=4,
                  n_downsample=2, context_norm="batch", slow_fast_gru=False, n_gru_layers=2,
                  encoder_dims=(32, 48, 64), fnet_dim=128, motion_dim=128, head_dim=128),
    # vpp-synth v2 candidates: "small" at 1/8 resolution (GRU, correlation and upsampling on
    # 4x fewer cells; the encoders' first stage strides), and the same with narrower encoders
    "fast": dict(hidden_dims=(64, 64, 64), shared_backbone=False, corr_levels=4, corr_radius=4,
                 n_downsample=3, context_norm="batch", slow_fast_gru=False, n_gru_layers=2,
                 encoder_dims=(32, 48, 64), fnet_dim=128, motion_dim=128, head_dim=128),
    "faster": dict(hidden_dims=(48, 48, 48), shared_backbone=False, corr_levels=4, corr_radius=4,
                   n_downsample=3, context_norm="batch", slow_fast_gru=False, n_gru_layers=2,
                   encoder_dims=(24, 32, 48), fnet_dim=96, motion_dim=96, head_dim=96),
    # completion-specific head (design 2 at 1/8): the refinement's correction is upsampled and
    # added to the full-resolution start, so the detail of the interpolated hints survives the
    # 1/8 grid (same weights as "fast": it warm-starts from it)
    "fast-residual": dict(hidden_dims=(64, 64, 64), shared_backbone=False, corr_levels=4, corr_radius=4,
                          n_downsample=3, context_norm="batch", slow_fast_gru=False, n_gru_layers=2,
                          encoder_dims=(32, 48, 64), fnet_dim=128, motion_dim=128, head_dim=128,
                          residual_init=True),
    # "fast-residual" whose encoders keep v1's strides (4) and read the images average-pooled to
    # half size (``input_pool``), instead of taking the extra stride in their first 7x7
    # convolution: the same cost, and every tensor of v1 (but the 1/8 mask head) means what it
    # was trained for (benchmarks/corr_wta.py: its features match better than "fast-residual"'s)
    "fast-residual-pooled": dict(hidden_dims=(64, 64, 64), shared_backbone=False, corr_levels=4, corr_radius=4,
                                 n_downsample=3, context_norm="batch", slow_fast_gru=False, n_gru_layers=2,
                                 encoder_dims=(32, 48, 64), fnet_dim=128, motion_dim=128, head_dim=128,
                                 residual_init=True, input_pool=2),
    "tiny": dict(hidden_dims=(32, 32, 32), shared_backbone=False, corr_levels=2, corr_radius=3,
                 n_downsample=2, context_norm="batch", slow_fast_gru=False, n_gru_layers=2,
                 encoder_dims=(16, 24, 32), fnet_dim=64, motion_dim=64, head_dim=64),
}

#: the published layer widths, used where a config does not name them
_WIDTHS: dict[str, Any] = dict(encoder_dims=(64, 96, 128), fnet_dim=256, motion_dim=128, head_dim=256)


class BasicEncoder(nn.Module):
    """Feature encoder: 7x7 conv, three residual stages (64, 96, 128), 1x1 to ``out_dim``."""

    def __init__(self, out_dim: int = 256, norm: str = "instance", downsample: int = 2,
                 widths: Sequence[int] = (64, 96, 128)) -> None:
        super().__init__()
        c1, c2, c3 = widths
        self.conv1 = nn.Conv2d(3, c1, 7, stride=1 + (downsample > 2), padding=3)
        self.norm1 = norm_layer(norm, c1)
        self.relu1 = nn.ReLU(inplace=True)
        self.layer1 = residual_stage(c1, c1, norm, 1)
        self.layer2 = residual_stage(c1, c2, norm, 1 + (downsample > 1))
        self.layer3 = residual_stage(c2, c3, norm, 1 + (downsample > 0))
        self.conv2 = nn.Conv2d(c3, out_dim, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.relu1(self.norm1(self.conv1(x)))
        x = self.layer3(self.layer2(self.layer1(x)))
        return self.conv2(x)


class MultiBasicEncoder(nn.Module):
    """Context encoder: the same trunk plus two more strided stages, with a (hidden, context) head
    pair at each of the three scales (module names ``outputs08/16/32`` as in the checkpoints)."""

    def __init__(self, dims: tuple[int, int, int], norm: str = "batch", downsample: int = 2,
                 widths: Sequence[int] = (64, 96, 128)) -> None:
        super().__init__()
        c1, c2, c = widths
        self.conv1 = nn.Conv2d(3, c1, 7, stride=1 + (downsample > 2), padding=3)
        self.norm1 = norm_layer(norm, c1)
        self.relu1 = nn.ReLU(inplace=True)
        self.layer1 = residual_stage(c1, c1, norm, 1)
        self.layer2 = residual_stage(c1, c2, norm, 1 + (downsample > 1))
        self.layer3 = residual_stage(c2, c, norm, 1 + (downsample > 0))
        self.layer4 = residual_stage(c, c, norm, 2)
        self.layer5 = residual_stage(c, c, norm, 2)
        # two heads per scale: [0] hidden state (tanh), [1] context (relu)
        self.outputs08 = nn.ModuleList(
            [nn.Sequential(ResidualBlock(c, c, norm, 1), nn.Conv2d(c, dims[2], 3, padding=1)) for _ in range(2)])
        self.outputs16 = nn.ModuleList(
            [nn.Sequential(ResidualBlock(c, c, norm, 1), nn.Conv2d(c, dims[1], 3, padding=1)) for _ in range(2)])
        self.outputs32 = nn.ModuleList([nn.Conv2d(c, dims[0], 3, padding=1) for _ in range(2)])

    def trunk(self, x: torch.Tensor) -> torch.Tensor:
        x = self.relu1(self.norm1(self.conv1(x)))
        return self.layer3(self.layer2(self.layer1(x)))

    def heads(self, x: torch.Tensor, num_layers: int) -> list[list[torch.Tensor]]:
        out = [[head(x) for head in self.outputs08]]
        if num_layers >= 2:
            x = self.layer4(x)
            out.append([head(x) for head in self.outputs16])
        if num_layers >= 3:
            x = self.layer5(x)
            out.append([head(x) for head in self.outputs32])
        return out


class BasicMotionEncoder(nn.Module):
    """Encodes the correlation samples and the current flow into 128 channels (126 + the flow)."""

    def __init__(self, corr_channels: int, dim: int = 128) -> None:
        super().__init__()
        half = dim // 2
        self.convc1 = nn.Conv2d(corr_channels, half, 1)
        self.convc2 = nn.Conv2d(half, half, 3, padding=1)
        self.convf1 = nn.Conv2d(2, half, 7, padding=3)
        self.convf2 = nn.Conv2d(half, half, 3, padding=1)
        self.conv = nn.Conv2d(2 * half, dim - 2, 3, padding=1)

    def forward(self, flow: torch.Tensor, corr: torch.Tensor) -> torch.Tensor:
        c = F.relu(self.convc2(F.relu(self.convc1(corr))))
        f = F.relu(self.convf2(F.relu(self.convf1(flow))))
        out = F.relu(self.conv(torch.cat([c, f], dim=1)))
        return torch.cat([out, flow], dim=1)


class BasicMultiUpdateBlock(nn.Module):
    """The multi-level GRU update: levels talk to their neighbours (pooled finer, resized coarser)."""

    def __init__(self, hidden_dims: tuple[int, int, int], n_gru_layers: int, corr_channels: int,
                 n_downsample: int, motion_dim: int = 128, head_dim: int = 256) -> None:
        super().__init__()
        self.n_gru_layers = n_gru_layers
        self.encoder = BasicMotionEncoder(corr_channels, motion_dim)
        enc_dim = motion_dim
        self.gru08 = ConvGRU(hidden_dims[2], enc_dim + hidden_dims[1] * (n_gru_layers > 1))
        self.gru16 = ConvGRU(hidden_dims[1], hidden_dims[0] * (n_gru_layers == 3) + hidden_dims[2])
        self.gru32 = ConvGRU(hidden_dims[0], hidden_dims[1])
        self.flow_head = FlowHead(hidden_dims[2], head_dim, 2)
        factor = 2 ** n_downsample
        self.mask = nn.Sequential(nn.Conv2d(hidden_dims[2], head_dim, 3, padding=1), nn.ReLU(inplace=True),
                                  nn.Conv2d(head_dim, factor * factor * 9, 1))

    def forward(self, net: list[torch.Tensor], inp: list[list[torch.Tensor]], corr: torch.Tensor | None = None,
                flow: torch.Tensor | None = None, iter08: bool = True, iter16: bool = True, iter32: bool = True,
                update: bool = True) -> Any:
        if iter32:
            net[2] = self.gru32(net[2], *inp[2], pool2x(net[1]))
        if iter16:
            if self.n_gru_layers > 2:
                net[1] = self.gru16(net[1], *inp[1], pool2x(net[0]), resize_to(net[2], net[1]))
            else:
                net[1] = self.gru16(net[1], *inp[1], pool2x(net[0]))
        if iter08:
            assert corr is not None and flow is not None
            motion = self.encoder(flow, corr)
            if self.n_gru_layers > 1:
                net[0] = self.gru08(net[0], *inp[0], motion, resize_to(net[1], net[0]))
            else:
                net[0] = self.gru08(net[0], *inp[0], motion)
        if not update:
            return net
        delta = self.flow_head(net[0])
        mask = 0.25 * self.mask(net[0])
        return net, mask, delta


def _normalized_grid_x(x: torch.Tensor, width: int) -> torch.Tensor:
    # the official code divides by width - 1, which is 0 for a pyramid level one column wide
    # (realtime config at image widths <= 96, default at <= 32) and turns the whole output
    # into NaN; here such a level is read at its single column. No Python branch on the width:
    # a traced (exported) graph keeps it symbolic, so a dynamic model traced where a level was
    # one column wide still divides by width - 1 at other sizes (``max(width - 1, 1)`` froze 1)
    return 2 * x / (width - 1 + (width == 1)) - 1


class CorrBlock1D:
    """'reg': the full row-wise correlation volume, pooled along the disparity axis into a pyramid;
    lookups sample 2r+1 points around ``x / 2**level`` with linear interpolation (zeros outside)."""

    def __init__(self, fmap1: torch.Tensor, fmap2: torch.Tensor, num_levels: int = 4, radius: int = 4) -> None:
        self.num_levels, self.radius = num_levels, radius
        b, d, h, w1 = fmap1.shape
        w2 = fmap2.shape[3]
        corr = torch.einsum("bdhi,bdhj->bhij", fmap1, fmap2) / math.sqrt(d)
        corr = corr.reshape(b * h * w1, 1, 1, w2)
        self.shape = (b, h, w1)
        self.pyramid = [corr]
        for _ in range(num_levels - 1):
            corr = F.avg_pool2d(corr, [1, 2], stride=[1, 2])
            self.pyramid.append(corr)

    def __call__(self, coords: torch.Tensor) -> torch.Tensor:
        b, h, w1 = self.shape
        r = self.radius
        x = coords[:, :1].permute(0, 2, 3, 1).reshape(b * h * w1, 1, 1, 1)
        dx = torch.linspace(-r, r, 2 * r + 1, device=coords.device, dtype=coords.dtype).view(2 * r + 1, 1)
        out = []
        for i, corr in enumerate(self.pyramid):
            xs = dx + x / 2 ** i  # (N, 1, 2r+1, 1)
            grid = torch.cat([_normalized_grid_x(xs, corr.shape[-1]), torch.zeros_like(xs)], dim=-1)
            sampled = F.grid_sample(corr, grid, align_corners=True)  # (N, 1, 1, 2r+1)
            out.append(sampled.view(b, h, w1, -1))
        return torch.cat(out, dim=-1).permute(0, 3, 1, 2).contiguous().float()


def _sample_rows(fmap_padded: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Linear interpolation along W at positions ``x`` (B, H, W1) of a feature map whose last
    axis was padded with one zero column on each side (B, D, H, W+2), so samples outside
    ``[0, W-1]`` fall on zeros: returns (B, D, H, W1)."""
    b, d, h, wp = fmap_padded.shape
    w1 = x.shape[-1]
    x0 = torch.floor(x)
    t = (x - x0).unsqueeze(1)
    i0 = x0.clamp(-1, wp - 2).long() + 1
    i1 = (x0 + 1).clamp(-1, wp - 2).long() + 1
    idx = torch.cat([i0, i1], dim=-1).unsqueeze(1).expand(b, d, h, 2 * w1)
    g = torch.gather(fmap_padded, 3, idx)
    return g[..., :w1] * (1 - t) + g[..., w1:] * t


class AltCorrBlock1D:
    """'alt': the same lookup without storing the volume: the right features are pooled along W
    (pooling commutes with the dot product) and interpolated at each sample, then dotted."""

    def __init__(self, fmap1: torch.Tensor, fmap2: torch.Tensor, num_levels: int = 4, radius: int = 4) -> None:
        self.num_levels, self.radius = num_levels, radius
        self.fmap1 = fmap1
        self.scale = math.sqrt(fmap1.shape[1])
        self.pyramid = [F.pad(fmap2, (1, 1))]
        for _ in range(num_levels - 1):
            fmap2 = F.avg_pool2d(fmap2, [1, 2], stride=[1, 2])
            self.pyramid.append(F.pad(fmap2, (1, 1)))

    def __call__(self, coords: torch.Tensor) -> torch.Tensor:
        x = coords[:, 0]  # (B, H, W1)
        r = self.radius
        out = []
        for i, f2 in enumerate(self.pyramid):
            xl = x / 2 ** i
            for k in range(-r, r + 1):
                warped = _sample_rows(f2, xl + k)
                out.append((warped * self.fmap1).sum(dim=1) / self.scale)
        return torch.stack(out, dim=1).float()


def _coords_grid(b: int, h: int, w: int, device: torch.device) -> torch.Tensor:
    ys, xs = torch.meshgrid(torch.arange(h, device=device), torch.arange(w, device=device), indexing="ij")
    return torch.stack([xs, ys], dim=0).float()[None].repeat(b, 1, 1, 1)


class RAFTStereo(nn.Module):
    """The network. ``forward`` takes images already in the network's input range ([-1, 1] for
    the official models) and returns ``(flow_low, flow_up)`` of the last iteration."""

    def __init__(self, config: str = "default", corr: str = "reg", mixed_precision: bool = False) -> None:
        super().__init__()
        if config not in CONFIGS:
            raise InputError(f"raft-stereo: config must be one of {sorted(CONFIGS)}, got {config!r}")
        if corr not in ("reg", "alt"):
            raise InputError(f"raft-stereo: corr must be 'reg' or 'alt', got {corr!r}")
        cfg = CONFIGS[config]
        self.cfg = cfg
        self.corr_impl = corr
        self.mixed_precision = mixed_precision
        #: with a start (``init_disparity``), the output is kept within ``start * (1 +- max_correction)``
        #: (None: unbounded); an inference setting, set by the matcher's option of that name
        self.max_correction: float | None = None
        hd = tuple(cfg["hidden_dims"])
        self.n_gru_layers = cfg["n_gru_layers"]
        self.n_downsample = cfg["n_downsample"]
        corr_channels = cfg["corr_levels"] * (2 * cfg["corr_radius"] + 1)
        width = {k: cfg.get(k, v) for k, v in _WIDTHS.items()}
        enc = tuple(width["encoder_dims"])
        # the encoders' own strides: the GRU's resolution less the input pooling's
        self.input_pool = int(cfg.get("input_pool", 1))
        enc_down = self.n_downsample - (self.input_pool.bit_length() - 1)
        self.cnet = MultiBasicEncoder(hd, cfg["context_norm"], enc_down, enc)
        self.update_block = BasicMultiUpdateBlock(hd, self.n_gru_layers, corr_channels, self.n_downsample,
                                                  width["motion_dim"], width["head_dim"])
        self.context_zqr_convs = nn.ModuleList(
            [nn.Conv2d(hd[i], hd[i] * 3, 3, padding=1) for i in range(self.n_gru_layers)])
        if cfg["shared_backbone"]:
            self.conv2 = nn.Sequential(ResidualBlock(enc[2], enc[2], "instance", 1),
                                       nn.Conv2d(enc[2], width["fnet_dim"], 3, padding=1))
        else:
            self.fnet = BasicEncoder(width["fnet_dim"], "instance", enc_down, enc)

    def _encoder_input(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W)`` -> what the encoders read: the image, or its ``input_pool`` x
        average-pooled copy (config ``input_pool``)."""
        return F.avg_pool2d(x, self.input_pool) if self.input_pool > 1 else x

    def _upsample(self, flow: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Convex combination of each low-res pixel's 3x3 neighbourhood, weights = softmax(mask)."""
        n, d, h, w = flow.shape
        f = 2 ** self.n_downsample
        mask = torch.softmax(mask.view(n, 1, 9, f, f, h, w), dim=2)
        nb = F.unfold(f * flow, (3, 3), padding=1).view(n, d, 9, 1, 1, h, w)
        up = torch.sum(mask * nb, dim=2)  # (n, d, f, f, h, w)
        return up.permute(0, 1, 4, 2, 5, 3).reshape(n, d, f * h, f * w)

    def _full_res(self, flow: torch.Tensor, mask: torch.Tensor, start_low: torch.Tensor | None,
                  start_full: torch.Tensor | None) -> torch.Tensor:
        """``(B, 1, H, W)`` full-resolution horizontal flow of the low-resolution ``flow``: its
        convex upsampling, or (residual head) the full-resolution start plus the upsampled
        correction ``flow - start_low``."""
        if start_low is None or start_full is None:
            return self._upsample(flow, mask.float())[:, :1]
        return start_full + self._upsample(flow - start_low, mask.float())[:, :1]

    def forward(self, left: torch.Tensor, right: torch.Tensor, iters: int = 12, context: torch.Tensor | None = None,
                record: dict[str, torch.Tensor] | None = None, corr: str | None = None,
                init_disparity: torch.Tensor | None = None, predictions: list[torch.Tensor] | None = None,
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """``record``, when given, receives the intermediates named as in the reference vectors
        (``fnet_left`` or ``conv2_left/right``, ``cnet_outputsXX_j`` pre-activation, ``corr_iter0``);
        ``corr`` overrides the correlation implementation for this call.

        ``init_disparity`` ``(B, 1, H, W)`` (positive px at input resolution, e.g. the interpolated
        hints) starts the refinement there instead of at zero flow (averaged down to the GRU's
        resolution). ``predictions``, when given, receives the upsampled flow ``(B, 1, H, W)`` of
        every iteration (for a sequence loss); the flow is detached between iterations as in
        the official training code, which changes no value."""
        corr_impl = self.corr_impl if corr is None else corr
        if corr_impl not in ("reg", "alt"):
            raise InputError(f"raft-stereo: corr must be 'reg' or 'alt', got {corr_impl!r}")
        dev_type = left.device.type
        amp = torch.autocast(dev_type, enabled=self.mixed_precision and dev_type == "cuda")
        with amp:
            if self.cfg["shared_backbone"]:
                if context is not None:
                    raise InputError("raft-stereo: a separate context image needs the default config")
                trunk = self.cnet.trunk(self._encoder_input(torch.cat([left, right], dim=0)))
                cnet_out = self.cnet.heads(trunk[: left.shape[0]], self.n_gru_layers)
                fmaps = self.conv2(trunk)
                # slices, not split(): an exported graph then keeps a symbolic batch size
                fmap1, fmap2 = fmaps[: left.shape[0]], fmaps[left.shape[0]:]
                if record is not None:
                    record["conv2_left"], record["conv2_right"] = fmap1.float(), fmap2.float()
            else:
                cnet_out = self.cnet.heads(self.cnet.trunk(self._encoder_input(left if context is None else context)),
                                           self.n_gru_layers)
                fmaps = self.fnet(self._encoder_input(torch.cat([left, right], dim=0)))
                fmap1, fmap2 = fmaps[: left.shape[0]], fmaps[left.shape[0]:]
                if record is not None:
                    record["fnet_left"] = fmap1.float()
            if record is not None:
                for lvl, name in zip(cnet_out, ("08", "16", "32")):
                    record[f"cnet_outputs{name}_0"], record[f"cnet_outputs{name}_1"] = lvl[0].float(), lvl[1].float()
            net = [torch.tanh(lvl[0]) for lvl in cnet_out]
            inp = [list(conv(torch.relu(lvl[1])).split(cast(nn.Conv2d, conv).out_channels // 3, dim=1))
                   for lvl, conv in zip(cnet_out, self.context_zqr_convs)]
        block = CorrBlock1D if corr_impl == "reg" else AltCorrBlock1D
        corr_fn = block(fmap1.float(), fmap2.float(), num_levels=self.cfg["corr_levels"],
                        radius=self.cfg["corr_radius"])
        b, _, h, w = net[0].shape
        coords0 = _coords_grid(b, h, w, net[0].device)
        coords1 = coords0.clone()
        start_low = start_full = None  # the start, for a residual head (config residual_init)
        if init_disparity is not None:
            low = _low_res_flow(init_disparity, 2 ** self.n_downsample, (h, w))
            coords1 = coords1 + low
            if self.cfg.get("residual_init", False):
                start_low, start_full = low, -init_disparity.float()
        three = self.n_gru_layers == 3
        two = self.n_gru_layers >= 2
        mask = coords1.new_zeros(0)  # (the upsampling weights, set by every iteration)
        flow_up = coords1[:, :1]
        for itr in range(iters):
            if predictions is not None and itr > 0:
                predictions.append(self._full_res(coords1 - coords0, mask, start_low, start_full))
            coords1 = coords1.detach()
            sampled = corr_fn(coords1)
            if record is not None and itr == 0:
                record["corr_iter0"] = sampled
            flow = coords1 - coords0
            with amp:
                if three and self.cfg["slow_fast_gru"]:
                    net = self.update_block(net, inp, iter32=True, iter16=False, iter08=False, update=False)
                if two and self.cfg["slow_fast_gru"]:
                    net = self.update_block(net, inp, iter32=three, iter16=True, iter08=False, update=False)
                net, mask, delta = self.update_block(net, inp, sampled, flow, iter32=three, iter16=two)
            # stereo: no vertical motion (a functional form, so exported graphs need no ScatterND)
            delta = torch.cat([delta[:, :1].float(), torch.zeros_like(delta[:, 1:], dtype=torch.float32)], dim=1)
            coords1 = coords1 + delta
            if itr == iters - 1:
                flow_up = self._full_res(coords1 - coords0, mask, start_low, start_full)
        if init_disparity is not None and self.max_correction is not None:
            flow_up = bounded_correction(flow_up, init_disparity, self.max_correction)
        if predictions is not None:
            predictions.append(flow_up)
        return coords1 - coords0, flow_up


def bounded_correction(flow: torch.Tensor, start: torch.Tensor, fraction: float) -> torch.Tensor:
    """``(B, 1, H, W)`` flow (``-disparity``, px) kept within ``fraction`` of the start's disparity
    ``start`` ``(B, 1, H, W)`` (positive px): ``-clamp(-flow, start (1 - f), start (1 + f))``.

    A trust region for a refinement that starts from the interpolated hints: a relative bound
    is a bound on the change of depth (``z = b f / d``), so far pixels, whose disparity is a few
    px, cannot be moved to many times their depth by a correction of a few px."""
    s = start.float()
    d = torch.minimum(torch.maximum(-flow[:, :1].float(), s * (1 - fraction)), s * (1 + fraction))
    return -d


def _low_res_flow(disparity: torch.Tensor, factor: int, size: tuple[int, int]) -> torch.Tensor:
    """``(B, 1, H, W)`` disparity -> ``(B, 2, H/f, W/f)`` initial flow ``(-d / f, 0)`` at the GRU resolution."""
    if disparity.dim() != 4 or disparity.shape[1] != 1:
        raise InputError(f"raft-stereo: init_disparity must be (B, 1, H, W), got {tuple(disparity.shape)}")
    d = F.avg_pool2d(disparity.float(), factor, stride=factor) if factor > 1 else disparity.float()
    if tuple(d.shape[2:]) != tuple(size):
        raise InputError(f"raft-stereo: init_disparity of {tuple(disparity.shape[2:])} does not fit the "
                         f"images (GRU resolution {size}, factor {factor})")
    return torch.cat([-d / factor, torch.zeros_like(d)], dim=1)


def prepare_images(images: torch.Tensor, *, normalize: bool) -> torch.Tensor:
    """RAFT-Stereo's input: ``(B, 3, H, W)`` RGB 0..255 -> 0..1, or [-1, 1] with ``normalize``.

    The one input preparation of the network, used by inference ([`RAFTStereoMatcher.prepare`][vpp4dc_torch.raft_stereo.RAFTStereoMatcher.prepare]),
    export ([`RAFTStereoExport`][vpp4dc_torch.raft_stereo.RAFTStereoExport]) and training (``vpp4dc_torch.train``). The published
    checkpoints take [-1, 1] (``normalize=True``); the vppdc variant and ``vpp4dc train`` runs
    take what their ``normalize`` option says.
    """
    x = images / 255.0
    return 2 * x - 1 if normalize else x


class RAFTStereoExport(nn.Module):
    """The matcher as a plain module for graph export: ``(left, right[, context][, hints])``,
    images (N, 3, H, W) float32 RGB 0..255 with H, W multiples of 32, ``hints`` (N, 1, H, W) the
    interpolated hints in px (``init_from_hints`` only: the refinement's start), -> (N, 1, H, W)
    disparity in pixels (``-flow_up``; padding, cropping, the hints' interpolation and NaN for
    negative values stay outside)."""

    def __init__(self, matcher: RAFTStereoMatcher, iters: int) -> None:
        super().__init__()
        self.net = matcher.model
        self.context_variant = matcher.context_variant
        self.normalize = matcher.input_normalize
        self.init_from_hints = matcher.init_from_hints
        self.iters = iters

    def forward(self, left: torch.Tensor, right: torch.Tensor, context: torch.Tensor | None = None,
                hints: torch.Tensor | None = None) -> torch.Tensor:
        n = self.normalize
        ctx = prepare_images(context, normalize=n) if (self.context_variant and context is not None) else None
        init = hints if self.init_from_hints else None
        _, flow_up = self.net(prepare_images(left, normalize=n), prepare_images(right, normalize=n),
                              iters=self.iters, context=ctx, init_disparity=init)
        return -flow_up


class RAFTStereoMatcher:
    """vpp4dc matcher running RAFT-Stereo.

    Args:
        weights: local checkpoint (official ``raftstereo-*.pth`` or vppdc's, DataParallel keys ok).
        config: ``"default"`` or ``"realtime"`` (must fit the checkpoint).
        context_variant: vppdc variant: the context encoder reads ``context`` (the real RGB), the
            feature encoder the virtual pair; images enter in 0..1 (default config only).
        normalize: vppdc variant only: map the 0..1 images to [-1, 1] (vppdc's ``--normalize``).
        iters: GRU iterations.
        corr: ``"reg"`` (full volume) or ``"alt"`` (memory-saving lookup, same result).
        mixed_precision: autocast to float16 on CUDA.
        device: ``"cpu"``, ``"cuda"`` or None (CUDA when available).
        init_from_hints: start the refinement from the interpolation of the hints (design 2
            of ``vpp4dc train``) instead of zero: ``info.uses_hints`` is then True and
            ``compute`` takes ``hints=`` (an ``(H, W)`` map, NaN where none); without any
            hint the start is zero.
        init: ``"nearest"`` or ``"linear"`` interpolation of the hints for ``init_from_hints``
            (use what the run was trained with: ``augmentation.init`` in its config.json).
        max_correction: with ``init_from_hints``, keep the output within ``start * (1 +-
            max_correction)`` of the interpolated hints (a fraction > 0, e.g. 0.5; None:
            unbounded): [`bounded_correction`][vpp4dc_torch.raft_stereo.bounded_correction],
            part of the network, so an ONNX export keeps it.

    Inputs of any size are padded (split evenly, replicate; zeros for the vppdc variant, as
    its test script does) to multiples of 32 and the output cropped back. The output is
    ``-flow_up`` in pixels; negative values (pointing the wrong way) become NaN.
    """

    divisor = 32

    def __init__(self, *, weights: str, config: str = "default", context_variant: bool = False,
                 normalize: bool = False, iters: int = 12, corr: str = "reg", mixed_precision: bool = False,
                 device: str | None = None, init_from_hints: bool = False, init: str = "nearest",
                 max_correction: float | None = None) -> None:
        if init not in ("nearest", "linear"):
            raise InputError(f"raft-stereo: init must be 'nearest' or 'linear', got {init!r}")
        if max_correction is not None:
            if isinstance(max_correction, bool) or not isinstance(max_correction, (int, float)) \
                    or not 0 < float(max_correction) < float("inf"):
                raise InputError(f"raft-stereo: max_correction must be a number > 0 (a fraction of the start's "
                                 f"disparity) or None, got {max_correction!r}")
            if not init_from_hints:
                raise InputError("raft-stereo: max_correction bounds the change of the start: it needs init_from_hints=True")
        if not isinstance(iters, (int, np.integer)) or iters < 1:
            raise InputError(f"raft-stereo: iters must be an integer >= 1, got {iters!r}")
        if context_variant and CONFIGS.get(config, {}).get("shared_backbone", False):
            raise InputError("raft-stereo: context_variant=True needs a config with a separate feature encoder "
                             "('default' as the vppdc model, or 'small' / 'tiny' from vpp4dc train)")
        self.device = resolve_device(device)
        self.model = RAFTStereo(config, corr=corr, mixed_precision=mixed_precision)
        state = load_state_dict(weights, network="raft-stereo", where=WEIGHTS_WHERE)
        state = {k: (v.float() if v.is_floating_point() else v) for k, v in state.items()}
        load_into(self.model, state, network="raft-stereo", source=f"{weights} (config={config!r})")
        self.model.max_correction = None if max_correction is None else float(max_correction)
        self.model.eval().to(self.device)
        self.weights_file = Path(weights)   # the file read (a shipped name resolves to its packaged file)
        self.config = config
        self.context_variant = bool(context_variant)
        self.normalize = bool(normalize)
        self.iters = int(iters)
        self.init_from_hints = bool(init_from_hints)
        self.init = init
        self.max_correction = self.model.max_correction
        extra = (", vppdc context" if context_variant else "") + (f", init from {init} hints" if init_from_hints else "")
        if self.max_correction is not None:
            extra += f", correction within {self.max_correction:g} of it"
        self._info = MatcherInfo(
            name="raft-stereo",
            description=f"RAFT-Stereo ({config}{extra}, {iters} iters)",
            max_disparity=None, divisor=self.divisor, uses_context=self.context_variant,
            uses_hints=self.init_from_hints,
        )

    @property
    def info(self) -> MatcherInfo:
        return self._info

    def export_module(self, iters: int | None = None) -> nn.Module:
        """[`RAFTStereoExport`][vpp4dc_torch.raft_stereo.RAFTStereoExport] of this matcher (``iters`` unrolled; default: the matcher's)."""
        return RAFTStereoExport(self, self.iters if iters is None else int(iters)).eval()

    def export_description(self) -> dict[str, Any]:
        """What [`vpp4dc.matching.model_description`][vpp4dc.matching.model_description] needs to know of the exported module."""
        name = f"raft-stereo-{self.config}" + ("-context" if self.context_variant else "")
        return dict(name=name, context="context" if self.context_variant else None, divisor=self.divisor,
                    pad_mode="zeros" if self.context_variant else "replicate",
                    hints="hints" if self.init_from_hints else None,
                    hints_init=self.init if self.init_from_hints else None)

    @property
    def input_normalize(self) -> bool:
        """Whether [`prepare_images`][vpp4dc_torch.raft_stereo.prepare_images] maps the images to [-1, 1]: always for the published
        form, ``normalize`` for the vppdc (context) variant."""
        return self.normalize or not self.context_variant

    def prepare(self, images: torch.Tensor) -> torch.Tensor:
        """[`prepare_images`][vpp4dc_torch.raft_stereo.prepare_images] with this matcher's normalisation (``(B, 3, H, W)`` 0..255 in)."""
        return prepare_images(images, normalize=self.input_normalize)

    @torch.no_grad()
    def run(self, left: torch.Tensor, right: torch.Tensor, context: torch.Tensor | None = None,
            iters: int | None = None, record: dict[str, torch.Tensor] | None = None, corr: str | None = None,
            init_disparity: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw network on 1x3xHxW 0..255 tensors (sizes multiple of 32): ``(flow_low, flow_up)``."""
        ctx = None
        if self.context_variant:
            if context is None:
                raise InputError("raft-stereo: context_variant=True needs the RGB context image")
            ctx = self.prepare(context.to(self.device))
        init = None if init_disparity is None else init_disparity.to(self.device)
        return self.model(self.prepare(left.to(self.device)), self.prepare(right.to(self.device)),
                          iters=self.iters if iters is None else iters, context=ctx, record=record, corr=corr,
                          init_disparity=init)

    def compute(self, left: NDArray[np.float32], right: NDArray[np.float32], *,
                context: NDArray[np.float32] | None = None, hints: NDArray[np.float32] | None = None
                ) -> NDArray[np.float32]:
        """``(H, W, C)`` float32 0..255 views (and the ``(H, W, 3)`` RGB ``context``, the ``(H, W)``
        ``hints`` map in pixels, NaN where none, as ``info`` asks) -> ``(H, W)`` float32
        disparity in pixels, NaN where the network points the wrong way."""
        return self.compute_batch([left], [right], contexts=None if context is None else [context],
                                  hints=None if hints is None else [hints])[0]

    def _init_map(self, hints: NDArray[np.float32], shape: tuple[int, int]) -> NDArray[np.float32]:
        """The interpolated hints ``(H, W)`` px (zero without any hint)."""
        from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation

        arr = np.asarray(hints, dtype=np.float32)
        valid = np.isfinite(arr) & (arr > 0)
        if not valid.any():
            return np.zeros(shape, dtype=np.float32)
        interp = linear_interpolation if self.init == "linear" else nearest_interpolation
        return interp(np.where(valid, arr, 0.0).astype(np.float32))

    def compute_batch(self, lefts: Sequence[NDArray[np.float32]], rights: Sequence[NDArray[np.float32]],
                      *, contexts: Sequence[NDArray[np.float32]] | None = None,
                      hints: Sequence[NDArray[np.float32]] | None = None) -> list[NDArray[np.float32]]:
        """[`compute`][vpp4dc_torch.raft_stereo.RAFTStereoMatcher.compute] for several frames of one size in one forward pass (``N`` frames in, ``N`` out)."""
        h, w = check_batch("raft-stereo", lefts, rights, contexts, hints if self.init_from_hints else None)
        mode = "zeros" if self.context_variant else "replicate"
        # the correlation pyramid halves the feature width corr_levels - 1 times: keep >= 1 column
        cfg = self.model.cfg
        min_w = 2 ** (cfg["n_downsample"] + cfg["corr_levels"] - 1)
        lt, pad = pad_to_multiple(torch.cat([image_to_tensor(x) for x in lefts]), self.divisor, mode, min_w)
        rt, _ = pad_to_multiple(torch.cat([image_to_tensor(x) for x in rights]), self.divisor, mode, min_w)
        ct = None
        if self.context_variant:
            if contexts is None:
                raise InputError("raft-stereo: context_variant=True needs the RGB context (info.uses_context)")
            ct, _ = pad_to_multiple(torch.cat([image_to_tensor(c) for c in contexts]), self.divisor, mode, min_w)
        it = None
        if self.init_from_hints:
            if hints is None or len(hints) != len(lefts):
                raise InputError("raft-stereo: init_from_hints=True needs the hints map of every frame (info.uses_hints)")
            maps = [torch.from_numpy(self._init_map(m, (h, w)))[None, None] for m in hints]
            it, _ = pad_to_multiple(torch.cat(maps), self.divisor, "replicate", min_w)
        _, flow_up = self.run(lt, rt, ct, init_disparity=it)
        out = []
        for i in range(len(lefts)):
            disp = -flow_up[i, 0, pad[2]: pad[2] + h, pad[0]: pad[0] + w].float().cpu().numpy()
            disp = np.ascontiguousarray(disp, dtype=np.float32)
            disp[~(disp >= 0)] = np.nan
            out.append(disp)
        return out
