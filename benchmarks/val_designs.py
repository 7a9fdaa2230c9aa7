"""The designs of ``vpp4dc train`` on one held-out procedural set (docs/training.md, issue 10).

    python benchmarks/val_designs.py LABEL=RUN_DIR[:CHECKPOINT] ... [--crop 256 256] [--samples 16]
        [--augmentation JSON] [--iters N]

Each run's network (RAFT-Stereo or PSMNet, as its ``config.json`` says; ``CHECKPOINT``: a file of
``RUN_DIR/checkpoints`` or any path, default the latest; ``all``: every checkpoint of the run, oldest
first) is validated on the same samples: stream 1 of seed 0 at ``--crop`` (PSMNet needs >= 256 x 256),
every run's own augmentation settings unless ``--augmentation`` or ``--iters`` set them for every
run (a probe of one regime, e.g. 500 random hints on KITTI-sized crops with KITTI's disparities:
``--crop 352 1216 --augmentation '{"density": [0.0012, 0.0012], "init": "linear", "scanlines": 0,
"disparity_fraction": [0.04, 0.08]}'``). Prints a markdown table: EPE and bad-3 of the network and
of the interpolated hints it starts from, and the relative depth error ``|z - z*| / z*`` (mean and
root mean square over the ground-truth pixels; with ``z = b f / d`` it is ``|d - d*| / d``,
independent of the virtual baseline; depths beyond ten times the truth count as ten times, as an
evaluation clips depth to the sensor's range) of both: the metric that weighs far pixels as the
real frames' MAE and RMSE in metres do.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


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
    ap.add_argument("--augmentation", type=json.loads, default={}, metavar="JSON",
                    help="VPPAugmentation options for every run, over each run's own (e.g. density, init, "
                         "scanlines, disparity_fraction)")
    ap.add_argument("--iters", type=int, default=None, help="refinement iterations (default: each run's val_iters)")
    args = ap.parse_args(argv)
    overrides: dict[str, object] = dict(args.augmentation)
    torch.set_num_threads(args.threads)
    print(f"held-out procedural samples: stream 1, seed 0, {args.samples} x {args.crop[0]}x{args.crop[1]}"
          f"{', ' + json.dumps(overrides) if overrides else ''}\n")
    print("| design | checkpoint | EPE px | bad-3 % | rel. depth error (mean / RMS) | "
          "interpolated hints: EPE px | bad-3 % | rel. depth error (mean / RMS) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for spec in args.runs:
        label, _, rest = spec.partition("=")
        run_text, _, ckpt_text = rest.partition(":")
        run = Path(run_text)
        saved = TrainConfig.from_json(json.loads((run / "config.json").read_text()))
        everything = sorted((run / "checkpoints").glob("step_*.pt"))
        if ckpt_text == "all":
            ckpts = everything
        elif ckpt_text:
            ckpts = [Path(ckpt_text) if Path(ckpt_text).is_file() else run / "checkpoints" / ckpt_text]
        else:
            ckpts = everything[-1:]
        if not ckpts:
            ap.error(f"{run}: no checkpoint in {run / 'checkpoints'}")
        augmentation = {**saved.augmentation, **overrides}
        for ckpt in ckpts:
            # the weights load as a warm start would (run checkpoints, exported files, PSMNet's .tar)
            cfg = attrs.evolve(saved, crop=tuple(args.crop), seed=0, val_samples=args.samples,
                               init_weights=str(ckpt), init_partial=False, augmentation=augmentation,
                               val_iters=args.iters or saved.val_iters)
            model = build_model(cfg, torch.device("cpu"))
            _, val_src, _ = make_sources("procedural", cfg.crop)
            data = VPPTrainingSet(val_src, cfg.make_augmentation(), seed=0, stream=1, length=args.samples)
            loader = torch.utils.data.DataLoader(data, batch_size=1, shuffle=False)
            rel = RelativeDepthErrors()
            m = validate_model(model, cfg, loader, torch.device("cpu"), each=rel.add)
            net_rel, init_rel = rel.result()
            print(f"| {label} | {ckpt.name} | {m['epe']:.3f} | {m['bad3']:.2f} | {net_rel[0]:.4f} / {net_rel[1]:.4f} | "
                  f"{m['init_epe']:.3f} | {m['init_bad3']:.2f} | {init_rel[0]:.4f} / {init_rel[1]:.4f} |", flush=True)
    return 0


def relative_depth_error(d: Any, gt: Any) -> Any:
    """``|d - d*| / d`` (= ``|z - z*| / z*``) per pixel of disparity tensors of one shape; a
    disparity below a tenth of the truth counts as that tenth (a depth clipped at ten times the truth)."""
    import torch

    return (d - gt).abs() / torch.maximum(d, gt / 10)


class RelativeDepthErrors:
    """``|d - d*| / d`` (= ``|z - z*| / z*``) over the ground-truth pixels of the batches given to
    `add`, for the network and for the interpolated hints; a disparity below a tenth of the truth
    counts as that tenth (the error of a depth clipped at ten times the truth)."""

    def __init__(self) -> None:
        self.sums = [0.0, 0.0, 0.0, 0.0]
        self.total = 0

    def add(self, pred: object, batch: dict[str, object]) -> None:
        import torch

        v = batch["valid"].bool()  # type: ignore[attr-defined]
        gt = batch["disparity"][v]  # type: ignore[index]
        for k, d in enumerate((pred.float()[v], batch["init"][v])):  # type: ignore[attr-defined, index]
            rel = relative_depth_error(d, gt)
            self.sums[2 * k] += float(rel.sum())
            self.sums[2 * k + 1] += float((rel * rel).sum())
        self.total += int(v.sum())

    def result(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """``((mean, rms) of the network, (mean, rms) of the interpolated hints)``."""
        n = max(self.total, 1)
        s = self.sums
        return (s[0] / n, (s[1] / n) ** 0.5), (s[2] / n, (s[3] / n) ** 0.5)


if __name__ == "__main__":
    sys.exit(main())
