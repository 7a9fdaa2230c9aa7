"""Where a design-2 network's relative depth errors come from, and what bounding its correction does.

    python benchmarks/far_errors.py [--weights vpp-synth-v2] [--iters 4] [--samples 16]

A diagnostic for issue 18 (docs/training.md). The network (a shipped tag of vpp4dc-torch or a
weights file with ``--config``) runs on the procedural validation samples (stream 1, seed 0,
192x320, the training augmentation of the shipped networks, linear start), and the relative depth
error ``|z - z*| / z*`` (= ``|d - d*| / d``, a disparity below a tenth of the truth counting as
that tenth, as in ``benchmarks/val_designs.py``) is split by the true disparity: far pixels
(``d* < --far`` px) against the rest. Then the same predictions bounded by
[`bounded_correction`][vpp4dc_torch.raft_stereo.bounded_correction] (the matcher option
``max_correction``) at several fractions, with the EPE, so the bound's cost shows beside its
effect.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv: list[str] | None = None) -> int:
    import torch
    from vpp4dc_torch.pretrained import get_weights
    from vpp4dc_torch.raft_stereo import bounded_correction
    from vpp4dc_torch.train import TrainConfig, VPPTrainingSet, build_model, make_sources, validate_model
    from val_designs import relative_depth_error  # the one definition (benchmarks/val_designs.py)

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default="vpp-synth-v2", help="a shipped raft-stereo tag or a weights file")
    ap.add_argument("--config", default=None, help="with a weights file: its configuration")
    ap.add_argument("--iters", type=int, default=4)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--far", type=float, default=4.0, help="far pixels: true disparity below this (px)")
    ap.add_argument("--fractions", type=float, nargs="+", default=[1.0, 0.5, 0.25, 0.1])
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    entry = get_weights("raft-stereo", args.weights)
    path = str(entry.path) if entry is not None else args.weights
    config = args.config or (str(entry.options["config"]) if entry is not None else None)
    if config is None:
        ap.error("--config is needed with a weights file")
    cfg = TrainConfig(config=config, init_from_hints=True, init_weights=path, crop=(192, 320), seed=0,
                      val_samples=args.samples, val_iters=args.iters,
                      augmentation={"density": [0.0005, 0.2], "init": "linear"})
    model = build_model(cfg, torch.device("cpu"))
    _, val_src, _ = make_sources("procedural", cfg.crop)
    data = VPPTrainingSet(val_src, cfg.make_augmentation(), seed=0, stream=1, length=args.samples)
    loader = torch.utils.data.DataLoader(data, batch_size=1, shuffle=False)
    bounds: list[float | None] = [None, *args.fractions]
    # per output: [abs err, rel, rel^2, n] over all pixels; per region: [rel^2, rel, n, rel > 1]
    total = {b: [0.0, 0.0, 0.0, 0] for b in bounds}
    region = {(b, r): [0.0, 0.0, 0, 0] for b in [None, "start"] for r in ("far", "near")}

    def each(pred: torch.Tensor, batch: dict[str, torch.Tensor]) -> None:
        v, gt, start = batch["valid"].bool(), batch["disparity"], batch["init"]
        outs = {b: (pred.float() if b is None else -bounded_correction(-pred.float(), start, b)) for b in bounds}
        for b, d in [*outs.items(), ("start", start)]:
            rel = relative_depth_error(d, gt)
            if b in total:
                t = total[b]
                t[0] += float((d - gt).abs()[v].sum())
                t[1] += float(rel[v].sum())
                t[2] += float((rel[v] ** 2).sum())
                t[3] += int(v.sum())
            if b is None or b == "start":
                for name, m in (("far", v & (gt < args.far)), ("near", v & (gt >= args.far))):
                    r = region[(b, name)]
                    r[0] += float((rel[m] ** 2).sum())
                    r[1] += float(rel[m].sum())
                    r[2] += int(m.sum())
                    r[3] += int((rel[m] > 1).sum())

    validate_model(model, cfg, loader, torch.device("cpu"), each=each)
    print(f"{args.weights} ({config}, {args.iters} iterations, linear start) on {args.samples} procedural "
          f"validation samples of 192x320 (stream 1, seed 0)\n")
    print(f"| pixels | share | network: rel. error mean / RMS | share of its squared rel. error | rel. error > 1 | "
          f"the start: mean / RMS |")
    print("|---|---:|---|---:|---:|---|")
    all_sq = sum(region[(None, r)][0] for r in ("far", "near"))
    n_all = sum(region[(None, r)][2] for r in ("far", "near"))
    for name, label in (("far", f"true disparity < {args.far:g} px"), ("near", f">= {args.far:g} px")):
        sq, s, n, big = region[(None, name)]
        ssq, ss, _, _ = region[("start", name)]
        n1 = max(n, 1)
        print(f"| {label} | {100 * n / max(n_all, 1):.1f} % | {s / n1:.4f} / {(sq / n1) ** 0.5:.4f} | "
              f"{100 * sq / max(all_sq, 1e-12):.1f} % | {100 * big / n1:.2f} % | {ss / n1:.4f} / {(ssq / n1) ** 0.5:.4f} |")
    print("\n| output | EPE px | rel. error mean / RMS |")
    print("|---|---:|---|")
    for b in bounds:
        e, s, sq, n = total[b]
        n = max(n, 1)
        label = "the network" if b is None else f"bounded, max_correction={b:g}"
        print(f"| {label} | {e / n:.3f} | {s / n:.4f} / {(sq / n) ** 0.5:.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
