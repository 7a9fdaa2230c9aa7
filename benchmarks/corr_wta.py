"""How well the feature encoders of the shipped networks can match: winner-take-all on their correlation volume.

    python benchmarks/corr_wta.py [--crop 192 320] [--samples 16] [--radius 4]

A diagnostic for issue 18 (docs/training.md): v2 (`vpp-synth-v2`, RAFT-Stereo `fast-residual`)
keeps v1's feature encoder frozen, but at 1/8 resolution, where the extra stride falls on its
first 7x7 convolution (trained at stride 1 in v1). This script asks, without any refinement,
whether the features it matches on still find the true disparity. For each encoder it builds the
1-D all-pairs correlation of the virtual pair (as the network's first correlation level does) and
takes, at every cell of its grid with ground truth, the disparity of the best match, by cosine
similarity and by the raw dot product the GRU reads (whose winner-take-all is poor for every
encoder: feature norms dominate it):

- **global**: over every disparity >= 0 of the row;
- **local**: within ``--radius`` cells of the refinement's start (the linear interpolation of the
  hints, averaged to the grid), the window the GRU looks up at its finest level.

Errors are in full-resolution pixels (a cell is 4 or 8 px) against the ground truth averaged to
the grid; the start's own error on that grid is the baseline row. Encoders: v1 (`vpp-synth`,
1/4); v2's (the same frozen tensors at 1/8); v1's 1/4 features average-pooled to 1/8 (what a
1/8 network would see if it kept v1's encoder as trained). Samples: the procedural validation
stream (stream 1, seed 0) with v2's training augmentation and the linear start.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any


def main(argv: list[str] | None = None) -> int:
    import numpy as np
    import torch
    import torch.nn.functional as F
    from vpp4dc_torch.raft_stereo import prepare_images
    from vpp4dc_torch.train import TrainConfig, VPPTrainingSet, make_sources

    from vpp4dc import create_matcher

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--crop", type=int, nargs=2, default=(192, 320))
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--radius", type=int, default=4)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    v1 = create_matcher("raft-stereo", weights="vpp-synth", device="cpu")
    v2 = create_matcher("raft-stereo", weights="vpp-synth-v2", device="cpu")
    encoders: list[tuple[str, Any, int, str]] = [
        ("v1 encoder (1/4, as trained)", v1, 4, ""),
        ("v2 encoder (v1's frozen tensors at 1/8: first conv at stride 2)", v2, 8, ""),
        ("v1 encoder at 1/4, its features average-pooled to 1/8", v1, 8, "features"),
        ("v1 encoder on the pair average-pooled to half size (1/8)", v1, 8, "input"),
    ]
    cfg = TrainConfig(crop=tuple(args.crop), augmentation={"density": [0.0005, 0.2], "init": "linear"})
    _, val_src, _ = make_sources("procedural", cfg.crop)
    data = VPPTrainingSet(val_src, cfg.make_augmentation(), seed=0, stream=1, length=args.samples)

    def chw(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))[None]

    def one(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(a)[None, None]

    def sample(i: int) -> dict[str, torch.Tensor]:
        """Item ``i`` of the validation stream, valid only at its hints."""
        s = data.sample(i)
        return {"left": chw(s.left), "right": chw(s.right), "init": one(s.init), "disparity": one(s.disparity),
                "valid": one(s.valid) & (one(s.hints) > 0)}

    def features(matcher: Any, batch: dict[str, torch.Tensor], pool: str) -> tuple[torch.Tensor, torch.Tensor]:
        n = matcher.input_normalize
        x = torch.cat([prepare_images(batch["left"].float(), normalize=n),
                       prepare_images(batch["right"].float(), normalize=n)], dim=0)
        if pool == "input":
            x = F.avg_pool2d(x, 2)
        with torch.no_grad():
            f = matcher.model.fnet(x).float()
        if pool == "features":
            f = F.avg_pool2d(f, 2)
        return f[:1], f[1:]

    def to_grid(a: torch.Tensor, valid: torch.Tensor, factor: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Masked mean of ``a`` over each ``factor`` cell, and the cells with any valid pixel."""
        w = valid.float()
        s = F.avg_pool2d(a * w, factor)
        c = F.avg_pool2d(w, factor)
        return s / c.clamp_min(1e-6), c > 0

    def texture(i: int) -> dict[str, torch.Tensor]:
        """A dense uniform-noise texture and its copy shifted by a constant disparity (4.5 to 40 px)."""
        rng = np.random.default_rng([1, i])
        h, w = args.crop
        d = float(rng.uniform(4.5, 40.0))
        left = rng.uniform(0, 255, (h, w, 3)).astype(np.float32)
        xs_ = np.arange(w, dtype=np.float32)
        right = np.stack([np.stack([np.interp(xs_ + d, xs_, left[y, :, k]) for k in range(3)], -1)
                          for y in range(h)]).astype(np.float32)  # right(x) = left(x + d)
        gt = np.full((h, w), d, np.float32)
        valid = np.zeros((h, w), bool)
        valid[:, : w - int(np.ceil(d))] = True  # pixels whose match is inside the target view
        start = gt + rng.uniform(-2, 2, (h, w)).astype(np.float32)
        return {"left": chw(left), "right": chw(right), "init": one(start), "disparity": one(gt), "valid": one(valid)}

    def wta(f1: torch.Tensor, f2: torch.Tensor, start: torch.Tensor, factor: int) -> list[torch.Tensor]:
        """Disparities (cells, (h, w)) of the best match: global (cosine), local (cosine), local (dot product)."""
        c, w = f1.shape[1], f1.shape[-1]
        dot = torch.einsum("bchx,bchy->bhxy", f1, f2)[0] / c ** 0.5  # (h, x_left, x_right)
        cos = torch.einsum("bchx,bchy->bhxy", F.normalize(f1, dim=1), F.normalize(f2, dim=1))[0]
        xs = torch.arange(w)
        disp = (xs[:, None] - xs[None, :]).float()  # d = x - x' (cells)
        ahead = disp[None] >= 0
        near = ahead & ((disp[None] - start[:, :, None] / factor).abs() <= args.radius)
        out = []
        for vol, mask in ((cos, ahead), (cos, near), (dot, near)):
            out.append((xs[None, :] - vol.masked_fill(~mask, float("-inf")).argmax(-1)).float())
        return out

    print(f"held-out samples: {args.samples} x {args.crop[0]}x{args.crop[1]}; local window +-{args.radius} cells "
          "around the start; EPE in full-resolution px against the ground truth averaged to the grid; "
          "'in cell': the share within one cell\n")
    print("| samples | features | grid | global, cosine: EPE px / in cell % | local, cosine | local, dot product "
          "(the GRU's lookup) | the start alone |")
    print("|---|---|---:|---|---|---|---|")
    for set_label, make in (("procedural, cells with hints", sample), ("random texture, constant shift", texture)):
        batches = [make(i) for i in range(args.samples)]
        for label, matcher, factor, pool in encoders:
            sums = np.zeros((4, 2))
            total = 0
            for batch in batches:
                gt, ok = to_grid(batch["disparity"].float(), batch["valid"], factor)
                start, _ = to_grid(batch["init"].float(), torch.ones_like(batch["valid"]), factor)
                gt, ok, start = gt[0, 0], ok[0, 0], start[0, 0]
                f1, f2 = features(matcher, batch, pool)
                for k, d in enumerate([*wta(f1, f2, start, factor), start / factor]):
                    err = (d * factor - gt)[ok].abs()
                    sums[k] += (float(err.sum()), float((err <= factor).sum()))
                total += int(ok.sum())
            m = sums / max(total, 1)
            cells = " | ".join(f"{e:.3f} / {100 * s:.1f}" for e, s in m)
            print(f"| {set_label} | {label} | 1/{factor} | {cells} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
