"""The designs of ``vpp4dc train`` on one held-out procedural set (docs/training.md, issue 10).

    python benchmarks/val_designs.py LABEL=RUN_DIR[:CHECKPOINT] ... [--crop 256 256] [--samples 16]

Each run's network (RAFT-Stereo or PSMNet, as its ``config.json`` says; ``CHECKPOINT``: a file of
``RUN_DIR/checkpoints`` or any path, default the latest) is validated on the same samples: stream 1
of seed 0 at ``--crop`` (PSMNet needs >= 256 x 256), every run's own augmentation settings. Prints
a markdown table: EPE and bad-3 of the network and of the interpolated hints it starts from.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    import json

    import attrs
    import torch
    from vpp4dc_torch.train import TrainConfig, VPPTrainingSet, build_model, make_sources, validate_model

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="LABEL=RUN_DIR[:CHECKPOINT]")
    ap.add_argument("--crop", type=int, nargs=2, default=(256, 256))
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(f"held-out procedural samples: stream 1, seed 0, {args.samples} x {args.crop[0]}x{args.crop[1]}\n")
    print("| design | checkpoint | EPE px | bad-3 % | interpolated hints: EPE px | bad-3 % |")
    print("|---|---|---:|---:|---:|---:|")
    for spec in args.runs:
        label, _, rest = spec.partition("=")
        run_text, _, ckpt_text = rest.partition(":")
        run = Path(run_text)
        saved = TrainConfig.from_json(json.loads((run / "config.json").read_text()))
        if ckpt_text:
            ckpt = Path(ckpt_text) if Path(ckpt_text).is_file() else run / "checkpoints" / ckpt_text
        else:
            ckpt = sorted((run / "checkpoints").glob("step_*.pt"))[-1]
        # the weights load as a warm start would (run checkpoints, exported files, PSMNet's .tar)
        cfg = attrs.evolve(saved, crop=tuple(args.crop), seed=0, val_samples=args.samples, init_weights=str(ckpt))
        model = build_model(cfg, torch.device("cpu"))
        _, val_src, _ = make_sources("procedural", cfg.crop)
        data = VPPTrainingSet(val_src, cfg.make_augmentation(), seed=0, stream=1, length=args.samples)
        loader = torch.utils.data.DataLoader(data, batch_size=1, shuffle=False)
        m = validate_model(model, cfg, loader, torch.device("cpu"))
        print(f"| {label} | {ckpt.name} | {m['epe']:.3f} | {m['bad3']:.2f} | {m['init_epe']:.3f} | "
              f"{m['init_bad3']:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
