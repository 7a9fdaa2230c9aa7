"""The ``vpp4dc train`` sub-command (registered by the torch plugin's ``register_commands`` hook).

Importing this module does not import torch; the command does when it runs.

    vpp4dc train --config small --init-from-hints --data procedural --steps 20000 \\
        --batch-size 4 --crop 192 256 --out runs/design2 --val-every 500 --threads 4
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .train import TrainConfig


def add_train_command(subparsers: Any) -> None:
    p = subparsers.add_parser("train", help="train a VPP matcher (RAFT-Stereo) with VPP augmentation on the fly",
                              description="Train a torch matcher on virtual-pattern pairs made on the fly from "
                                          "procedural scenes or a stereo set; see docs/training.md.")
    p.add_argument("--matcher", default="raft-stereo", choices=["raft-stereo", "psmnet"],
                   help="network to train: raft-stereo (RGB-context form) or psmnet (design 3, fine-tuned "
                        "from --init-weights)")
    p.add_argument("--init-weights", default=None, metavar="FILE",
                   help="start from these weights (a local checkpoint: PSMNet's KITTI 2015 .tar, a run's step_*.pt "
                        "or model.safetensors); the optimizer and schedule start fresh")
    p.add_argument("--config", default="small", help="network configuration: tiny, small (<= 3 M params), default")
    p.add_argument("--init-from-hints", action="store_true",
                   help="design 2: start the GRU refinement from the interpolated hints instead of zero flow")
    p.add_argument("--data", default="procedural",
                   help="'procedural' (random scenes on the fly), a scene cache folder (scene_*.npz) or a stereo "
                        "set (SceneFlow, Middlebury, KITTI 2012/2015, left/ right/ disparity/)")
    p.add_argument("--steps", type=int, default=1000, help="optimizer steps of the whole run")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--crop", type=int, nargs=2, default=(192, 256), metavar=("H", "W"),
                   help="training crop, multiples of 32")
    p.add_argument("--lr", type=float, default=2e-4, help="peak learning rate (one-cycle schedule)")
    p.add_argument("--weight-decay", type=float, default=1e-5)
    p.add_argument("--iters", type=int, default=8, help="GRU iterations in training")
    p.add_argument("--val-iters", type=int, default=12, help="GRU iterations in validation")
    p.add_argument("--gamma", type=float, default=0.9, help="sequence-loss decay")
    p.add_argument("--init", choices=["nearest", "linear", "mixed"], default="nearest",
                   help="interpolation of the hints (mixed: either, per sample)")
    p.add_argument("--augmentation", default=None,
                   help="JSON object of VPPAugmentation options, e.g. '{\"density\": [0.01, 0.05]}'")
    p.add_argument("--no-normalize", action="store_true", help="feed images in 0..1 instead of [-1, 1]")
    p.add_argument("--out", required=True, help="run folder (checkpoints, losses.csv/png, config.json, weights)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--stop-after", type=int, default=None, help="stop (with a checkpoint) after this step")
    p.add_argument("--val-every", type=int, default=0, help="validate every K steps (0: never)")
    p.add_argument("--val-samples", type=int, default=16)
    p.add_argument("--checkpoint-every", type=int, default=100)
    p.add_argument("--keep", type=int, default=3, help="checkpoints kept (0: all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None,
                   help="CPU threads of this process: torch, OpenCV, BLAS and vpp4dc's compiled loops")
    p.add_argument("--workers", type=int, default=0, help="DataLoader workers (batches do not depend on it)")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    p.add_argument("--mixed-precision", action="store_true", help="float16 autocast on CUDA")
    p.add_argument("--zero-init-head", action="store_true",
                   help="start the flow head's last layer at zero (with --init-from-hints: the untrained network "
                        "returns the interpolated hints)")
    p.add_argument("--init-partial", action="store_true",
                   help="with --init-weights: take the tensors that fit the model, start the others fresh "
                        "(e.g. a warm start at another resolution)")
    p.add_argument("--relative-weight", type=float, default=0.0,
                   help="weight of the relative error |d - gt| / max(gt, 1) in the loss (far pixels count more)")
    p.add_argument("--freeze", nargs="+", default=[], metavar="PREFIX",
                   help="with --init-weights: keep the parameters under these module paths fixed "
                        "(e.g. fnet cnet: RAFT-Stereo's feature and context encoders)")
    p.set_defaults(func=run)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The [`TrainConfig`][vpp4dc_torch.train.TrainConfig] that parsed ``vpp4dc train`` arguments describe
    (``--init`` goes into the augmentation unless ``--augmentation`` names one)."""
    from vpp4dc.errors import InputError

    from .train import TrainConfig

    try:
        augmentation = json.loads(args.augmentation) if args.augmentation else {}
    except json.JSONDecodeError as exc:
        raise InputError(f"--augmentation: not valid JSON ({exc})") from None
    if not isinstance(augmentation, dict):
        raise InputError("--augmentation: expected a JSON object")
    augmentation.setdefault("init", args.init)
    return TrainConfig(matcher=args.matcher, config=args.config, init_from_hints=args.init_from_hints,
                       init_weights=args.init_weights, data=args.data,
                       steps=args.steps, batch_size=args.batch_size, crop=tuple(args.crop), lr=args.lr,
                       weight_decay=args.weight_decay, iters=args.iters, val_iters=args.val_iters, gamma=args.gamma,
                       seed=args.seed, val_every=args.val_every, val_samples=args.val_samples,
                       checkpoint_every=args.checkpoint_every, keep=args.keep, normalize=not args.no_normalize,
                       augmentation=augmentation, mixed_precision=args.mixed_precision,
                       zero_init_head=args.zero_init_head, init_partial=args.init_partial,
                       relative_weight=args.relative_weight, freeze=tuple(args.freeze))


def train_command(cfg: TrainConfig, out: str) -> list[str]:
    """The ``vpp4dc train`` arguments (after ``train``) that make a run of ``cfg`` in ``out``:
    parsed back, they give ``cfg`` again (what a weights card prints as its recipe).

    Every field is written, defaults included, so the command does not depend on the defaults
    of the version that reads it (an augmentation without ``init`` comes back with the
    command's ``--init nearest``, as every config ``vpp4dc train`` writes has one);
    ``init_weights`` and ``data`` are written as given (a card passes file names, not the
    paths of the machine that trained).
    """
    argv = ["--matcher", cfg.matcher, "--config", cfg.config]
    argv += ["--init-from-hints"] if cfg.init_from_hints else []
    argv += ["--init-weights", cfg.init_weights] if cfg.init_weights else []
    argv += ["--data", cfg.data, "--steps", str(cfg.steps), "--batch-size", str(cfg.batch_size),
             "--crop", str(cfg.crop[0]), str(cfg.crop[1]), "--lr", repr(cfg.lr),
             "--weight-decay", repr(cfg.weight_decay), "--iters", str(cfg.iters), "--val-iters", str(cfg.val_iters),
             "--gamma", repr(cfg.gamma)]
    argv += ["--augmentation", json.dumps(cfg.augmentation, sort_keys=True)]
    argv += [] if cfg.normalize else ["--no-normalize"]
    argv += ["--val-every", str(cfg.val_every), "--val-samples", str(cfg.val_samples),
             "--checkpoint-every", str(cfg.checkpoint_every), "--keep", str(cfg.keep), "--seed", str(cfg.seed)]
    argv += ["--mixed-precision"] if cfg.mixed_precision else []
    argv += ["--zero-init-head"] if cfg.zero_init_head else []
    argv += ["--init-partial"] if cfg.init_partial else []
    argv += ["--relative-weight", repr(cfg.relative_weight)] if cfg.relative_weight else []
    argv += ["--freeze", *cfg.freeze] if cfg.freeze else []
    return [*argv, "--out", out]


def run(args: argparse.Namespace) -> int:
    from .train import train

    cfg = config_from_args(args)
    summary = train(cfg, args.out, resume=args.resume, stop_after=args.stop_after, threads=args.threads,
                    workers=args.workers, device=args.device)
    json.dump(summary, sys.stdout, indent=2, default=float)
    sys.stdout.write("\n")
    return 0
