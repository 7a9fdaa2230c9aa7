"""Pattern + projection for a batch of frames in torch (GPU or CPU), e.g. in a training loop.

:class:`TorchProjector` paints the virtual pattern of a batch of frames of one size in one
pass of tensor operations: the taps of every hint, the highest-weight winner per pixel
(``scatter_reduce`` on integer keys), the values, the left padding, the splatting into the
target view, the occlusion layers and the re-projection of occluded hints. It follows the
rules of :mod:`vpp4dc.projection.projector` step by step, and gives the same pairs as
``VirtualPatternProjector(backend="numpy")`` with the same options and seeds (the compiled
backend differs from that in the last bit of a few sums only):

* bit for bit when the batch's common left padding equals the frame's own (always for a
  batch of one, and for frames whose hints need the same padding);
* otherwise every frame sits ``pad_left - own_pad`` columns further right and its values
  agree within 1e-4 grey levels: the sub-pixel position ``x + P - d`` is then rounded at a
  different magnitude (masks agree exactly except, very rarely, a splat weight of exactly
  one half);
* on a GPU the float64 sums are atomic, so their order (and the last bit of a few values)
  may vary from run to run.

Random values are drawn with each frame's ``numpy.random.Generator`` exactly as the CPU
pattern draws them (so the same seed gives the same values), then moved to the device; the
adaptive weights are looked up on the device from the same table as the CPU pattern.
Supported patterns: :class:`~vpp4dc.projection.pattern.RandomPattern`, :class:`~vpp4dc.projection.pattern.RGBPattern`
and :class:`~vpp4dc.projection.pattern.AdaptivePattern` (values from either).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import attrs
import numpy as np
import torch
from numpy.typing import NDArray

from vpp4dc.errors import InputError
from vpp4dc.geometry.hints import Hints
from vpp4dc.projection.pattern import (
    AdaptivePattern,
    RandomPattern,
    RGBPattern,
    _rounded_grey,
    patch_offsets,
    spatial_weights,
)
from vpp4dc.projection.projector import VirtualPair, VirtualPatternProjector


@attrs.frozen(eq=False)
class BatchPair:
    """Virtual pairs of a batch, as tensors on the projector's device.

    Attributes:
        left: ``(B, Hp, Wp, C)`` float32 reference views, 0..255.
        right: ``(B, Hp, Wp, C)`` float32 target views.
        left_mask: ``(B, Hp, Wp)`` bool, painted reference pixels.
        right_coverage: ``(B, Hp, Wp)`` float32 splatted weight per target pixel, capped at 1.
        occluded: ``(B, Hp, Wp)`` bool, painted reference pixels that re-project the foreground.
        pad_left: columns added on the left (common to the batch).
        pad_bottom: rows added at the bottom.
        shape: ``(H, W)`` of the frames.
    """

    left: torch.Tensor
    right: torch.Tensor
    left_mask: torch.Tensor
    right_coverage: torch.Tensor
    occluded: torch.Tensor
    pad_left: int
    pad_bottom: int
    shape: tuple[int, int]

    def pairs(self) -> list[VirtualPair]:
        """The batch as numpy :class:`~vpp4dc.projection.projector.VirtualPair` objects (copied to the CPU)."""
        out = []
        for b in range(self.left.shape[0]):
            out.append(VirtualPair(
                left=self.left[b].cpu().numpy(), right=self.right[b].cpu().numpy(),
                left_mask=self.left_mask[b].cpu().numpy(), right_coverage=self.right_coverage[b].cpu().numpy(),
                occluded=self.occluded[b].cpu().numpy(), pad_left=self.pad_left, pad_bottom=self.pad_bottom,
                shape=self.shape))
        return out


def _round_up(value: int, divisor: int) -> int:
    return -(-value // divisor) * divisor


@attrs.frozen
class TorchProjector:
    """Batched projection on ``device`` with the options of ``projector`` (fill, pad,
    occlusion, occlusion_margin, splat)."""

    projector: VirtualPatternProjector = attrs.field(factory=VirtualPatternProjector)
    device: str = "cpu"

    def project_batch(
        self,
        hints: Sequence[Hints],
        pattern: Any,
        images: Sequence[NDArray[np.float32] | None],
        rngs: Sequence[np.random.Generator],
        *,
        divisor: int = 1,
    ) -> BatchPair:
        """Project ``B`` frames of one size.

        Args:
            hints: ``B`` :class:`~vpp4dc.geometry.hints.Hints` of one shape ``(H, W)``.
            pattern: a Random-, RGB- or AdaptivePattern.
            images: ``B`` ``(H, W, 3)`` float32 RGB 0..255 images (None where the pattern needs none).
            rngs: ``B`` generators, consumed exactly as the CPU projector consumes them.
            divisor: the padded height and width are multiples of this.
        """
        dev = torch.device(self.device)
        opt = self.projector
        if not (len(hints) == len(images) == len(rngs)) or not hints:
            raise InputError("project_batch: give as many hints, images and generators, at least one")
        shape = hints[0].shape
        if any(hh.shape != shape for hh in hints):
            raise InputError(f"project_batch: every frame must have the shape {shape}, got {[hh.shape for hh in hints]}")
        if divisor < 1:
            raise InputError(f"divisor: must be >= 1, got {divisor}")
        inner = pattern.values_from if isinstance(pattern, AdaptivePattern) else pattern
        if not isinstance(pattern, (RandomPattern, RGBPattern, AdaptivePattern)) or not isinstance(
                inner, (RandomPattern, RGBPattern)):
            raise InputError(f"project_batch: {type(pattern).__name__} is not supported (Random, RGB, Adaptive)")
        h, w = shape
        bsz = len(hints)
        ps = int(pattern.patch_size)
        p2 = ps * ps
        channels = int(pattern.channels)
        counts = [len(hh) for hh in hints]
        n = sum(counts)
        if n == 0:
            hp, wp = _round_up(h, divisor), _round_up(w, divisor)
            blank = torch.full((bsz, hp, wp, channels), opt.fill, dtype=torch.float32, device=dev)
            none = torch.zeros((bsz, hp, wp), dtype=torch.bool, device=dev)
            return BatchPair(blank, blank.clone(), none, torch.zeros((bsz, hp, wp), device=dev), none.clone(),
                             wp - w, hp - h, shape)
        if any(c == 0 for c in counts):
            raise InputError("project_batch: a frame without hints (project it on its own)")
        frame = torch.repeat_interleave(torch.arange(bsz, device=dev), torch.tensor(counts, device=dev))
        hy = torch.from_numpy(np.concatenate([hh.y for hh in hints]).astype(np.int64)).to(dev)
        hx = torch.from_numpy(np.concatenate([hh.x for hh in hints]).astype(np.int64)).to(dev)
        hd = torch.from_numpy(np.concatenate([hh.disparity for hh in hints])).to(dev)
        local = torch.from_numpy(np.concatenate([np.arange(c) for c in counts]).astype(np.int64)).to(dev)
        # rank in the order (disparity, index): within a frame the same order as the CPU's
        order = torch.sort(hd, stable=True).indices
        rank = torch.empty_like(order)
        rank[order] = torch.arange(n, device=dev)
        dy_np, dx_np = patch_offsets(ps)
        dy = torch.from_numpy(dy_np.astype(np.int64)).to(dev)[:, None]
        dx = torch.from_numpy(dx_np.astype(np.int64)).to(dev)[:, None]
        ty, tx = hy[None, :] + dy, hx[None, :] + dx  # (P2, N)
        inside = (ty >= 0) & (ty < h) & (tx >= 0) & (tx < w)
        tyc, txc = ty.clamp(0, h - 1), tx.clamp(0, w - 1)

        # 1. weights and the winners of the reference view
        if isinstance(pattern, AdaptivePattern):
            lut = np.exp(-(np.arange(257, dtype=np.float64) ** 2) / (2.0 * pattern.sigma_i ** 2))
            lut[256] = 0.0
            table = spatial_weights(ps, pattern.sigma_xy).astype(np.float64)[:, None] * lut[None, :]
            table[table <= pattern.threshold] = 0.0
            table[(dy_np == 0) & (dx_np == 0), :] = 1.0
            table_t = torch.from_numpy(table.astype(np.float32)).to(dev)
            grey = torch.from_numpy(np.stack([_rounded_grey(np.asarray(im, np.float32)).astype(np.int64)
                                              for im in images])).to(dev)  # (B, H, W)
            g_tap = grey[frame[None, :].expand(p2, n), tyc, txc]
            g_c = grey[frame, hy, hx][None, :]
            diff = (g_tap - g_c).abs()
            weights = torch.gather(table_t, 1, diff)
        else:
            weights = torch.from_numpy(spatial_weights(ps)).to(dev)[:, None].expand(p2, n)
        q = torch.round(weights * float(1 << 20)).to(torch.int64)
        cand = inside & (q > 0)
        key = (q << 26) | rank[None, :]
        pix = (frame[None, :] * h + tyc) * w + txc
        best = torch.zeros(bsz * h * w, dtype=torch.int64, device=dev)
        best.scatter_reduce_(0, pix[cand], key[cand], reduce="amax")
        win = cand & (best[pix] == key)
        wk, wh = torch.nonzero(win, as_tuple=True)  # (k, hint) order: within a frame, the CPU's
        py, px = ty[wk, wh], tx[wk, wh]
        pd, pf = hd[wh], frame[wh]

        # values: drawn with each frame's generator as the CPU pattern does
        pv = self._values(inner, ps, images, rngs, counts, wh, wk, local, frame, tyc, txc, hy, hx, dev, channels)

        # 2. padding: each frame's own, then the batch's largest
        pad_left = 0
        if opt.pad:
            need = (pd - px) if opt.splat else torch.round(pd - px)
            per = torch.full((bsz,), -math.inf, dtype=torch.float64, device=dev)
            per.scatter_reduce_(0, pf, need, reduce="amax")
            pads = torch.clamp(torch.ceil(per), min=0).to(torch.int64)
            if opt.splat:
                low = torch.full((bsz,), math.inf, dtype=torch.float64, device=dev)
                low.scatter_reduce_(0, pf, (px + pads[pf]).double() - pd, reduce="amin")
                pads = pads + (low < 0).to(torch.int64)
            pad_left = int(pads.max())
        wp = _round_up(w + pad_left, divisor)
        pad_left = wp - w
        hp = _round_up(h, divisor)
        size = hp * wp

        # 3. target view
        t = (px + pad_left).double() - pd
        if not opt.pad:
            keep = t >= 0
            py, px, pd, pf, pv, t = py[keep], px[keep], pd[keep], pf[keep], pv[keep], t[keep]
        c0 = torch.floor(t) if opt.splat else torch.round(t)
        beta = t - c0 if opt.splat else torch.zeros_like(t)
        tid0 = pf * size + py * wp + c0.to(torch.int64)
        spl = beta > 0
        tid1 = tid0 + spl.to(torch.int64)
        total = bsz * size

        # 4. occlusion: the foreground is within the margin of the largest disparity
        if opt.occlusion:
            dmax = torch.full((total,), -math.inf, dtype=torch.float64, device=dev)
            dmax.scatter_reduce_(0, tid0, pd, reduce="amax")
            dmax.scatter_reduce_(0, tid1[spl], pd[spl], reduce="amax")
            dmax -= opt.occlusion_margin
            front0 = pd >= dmax[tid0]
            front1 = ~spl | (pd >= dmax[tid1])
        else:
            front0 = torch.ones_like(spl)
            front1 = torch.ones_like(spl)
        one_minus = 1.0 - beta
        w0 = one_minus * front0
        w1 = beta * front1
        v64 = pv.double()

        def sums(index: torch.Tensor, weight: torch.Tensor, values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            """Per target pixel, the sum of ``weight`` and of ``weight * values``, in index order (CPU)."""
            ws = torch.zeros(total, dtype=torch.float64, device=dev).index_add_(0, index, weight)
            vs = torch.zeros((total, channels), dtype=torch.float64, device=dev).index_add_(
                0, index, weight[:, None] * values)
            return ws, vs

        fw0, fv0 = sums(tid0, w0, v64)
        fw1, fv1 = sums(tid1, w1, v64)
        wsum = fw0 + fw1
        fsum = fv0 + fv1
        norm = torch.clamp(wsum, min=1.0)
        uncovered = 1.0 - torch.clamp(wsum, max=1.0)
        out = fsum / norm[:, None]
        if opt.fill != 0:
            out_plain = out + opt.fill * uncovered[:, None]
        else:
            out_plain = out
        cover = torch.clamp(wsum, max=1.0)
        back0, back1 = ~front0, ~front1
        has_b = torch.zeros(total, dtype=torch.bool, device=dev)
        if bool(back0.any()) or bool(back1.any()):
            bw0, bv0 = sums(tid0[back0], one_minus[back0], v64[back0])
            bw1, bv1 = sums(tid1[back1], beta[back1], v64[back1])
            wb = bw0 + bw1
            below = (bv0 + bv1) / torch.clamp(wb, min=1.0)[:, None] + opt.fill * (1.0 - torch.clamp(wb, max=1.0))[:, None]
            has_b[tid0[back0]] = True
            has_b[tid1[back1]] = True
            out_plain = torch.where(has_b[:, None], out + below * uncovered[:, None], out_plain)
            cover = torch.where(has_b, torch.clamp(wsum + wb, max=1.0), cover)
        touched = torch.zeros(total, dtype=torch.bool, device=dev)
        touched[tid0] = True
        touched[tid1[spl]] = True
        right = torch.full((total, channels), opt.fill, dtype=torch.float32, device=dev)
        right[touched] = out_plain[touched].float()
        coverage = torch.zeros(total, dtype=torch.float32, device=dev)
        coverage[touched] = cover[touched].float()

        # 5. reference view; occluded painted pixels re-project what the target shows
        left = torch.full((total, channels), opt.fill, dtype=torch.float32, device=dev)
        lidx = pf * size + py * wp + px + pad_left
        left[lidx] = pv
        left_mask = torch.zeros(total, dtype=torch.bool, device=dev)
        left_mask[lidx] = True
        occluded = torch.zeros(total, dtype=torch.bool, device=dev)
        occ = torch.where(beta <= 0.5, ~front0, ~front1)
        if bool(occ.any()):
            ot0 = tid0[occ]
            ob = beta[occ].float()[:, None]
            lv = (1.0 - ob) * right[ot0] + ob * right[torch.clamp(ot0 + 1, max=total - 1)]
            left[lidx[occ]] = lv
            occluded[lidx[occ]] = True
        view = (bsz, hp, wp)
        return BatchPair(left.view(*view, channels), right.view(*view, channels), left_mask.view(view),
                         coverage.view(view), occluded.view(view), int(pad_left), int(hp - h), shape)

    @staticmethod
    def _values(inner: Any, ps: int, images: Sequence[Any], rngs: Sequence[np.random.Generator], counts: list[int],
                wh: torch.Tensor, wk: torch.Tensor, local: torch.Tensor, frame: torch.Tensor, tyc: torch.Tensor,
                txc: torch.Tensor, hy: torch.Tensor, hx: torch.Tensor, dev: torch.device, channels: int) -> torch.Tensor:
        if isinstance(inner, RandomPattern):
            per = 1 if inner.uniform else ps * ps
            draws = [rng.integers(0, 256, size=(per * c, inner.channels), dtype=np.uint8) for rng, c in zip(rngs, counts)]
            starts = np.concatenate([[0], np.cumsum([d.shape[0] for d in draws])[:-1]]).astype(np.int64)
            table = torch.from_numpy(np.concatenate(draws)).to(dev)
            counts_t = torch.tensor(counts, device=dev)
            idx = local[wh] if inner.uniform else wk * counts_t[frame[wh]] + local[wh]
            return table[torch.from_numpy(starts).to(dev)[frame[wh]] + idx].float()
        from vpp4dc.projection.pattern import luminance

        planes = [np.asarray(im, np.float32) for im in images]
        if inner.grey:
            planes = [luminance(im)[..., None] for im in planes]
        imgs = torch.from_numpy(np.stack(planes)).to(dev)  # (B, H, W, C)
        f = frame[wh]
        if inner.uniform:
            return imgs[f, hy[wh], hx[wh]].contiguous()
        return imgs[f, tyc[wk, wh], txc[wk, wh]].contiguous()


def bench_batch(rgb: NDArray[np.float32], depth: NDArray[np.float64], hints: Hints, batch: int = 16,
                runs: int = 10) -> str:
    """One benchmark row: ms per frame of a GPU batch against the CPU projector (KITTI frames)."""
    import time

    from vpp4dc.projection.pattern import AdaptivePattern as _Adaptive

    pattern = _Adaptive()
    cpu = VirtualPatternProjector()
    gpu = TorchProjector(device="cuda")
    hs, ims = [hints] * batch, [rgb] * batch
    for _ in range(3):
        gpu.project_batch(hs, pattern, ims, [np.random.default_rng(i) for i in range(batch)])
    torch.cuda.synchronize()
    t = time.perf_counter()
    for _ in range(runs):
        gpu.project_batch(hs, pattern, ims, [np.random.default_rng(i) for i in range(batch)])
    torch.cuda.synchronize()
    g = (time.perf_counter() - t) / runs / batch * 1e3
    t = time.perf_counter()
    for i in range(batch):
        cpu.project(hints, pattern, rgb, np.random.default_rng(i))
    c = (time.perf_counter() - t) / batch * 1e3
    return f"GPU {g:.2f} ms/frame, CPU {c:.2f} ms/frame: {c / g:.1f}x ({torch.cuda.get_device_name()})"
