"""Ship a checkpoint of a ``vpp4dc train`` run as the packaged weights ``vpp-synth``.

    python plugins/vpp4dc-torch/tools/ship_weights.py RUN_DIR [--checkpoint step_004000.pt] \\
        [--evaluation EVAL.md] [--notes NOTES.md]

Writes, inside ``vpp4dc_torch/weights/``:

- ``raft-stereo-small-vpp-synth.safetensors``: the model's state dict in float16 (safetensors,
  metadata ``vpp4dc``: JSON of the run config, step and source checkpoint sha256; the file is
  byte-reproducible from the checkpoint);
- ``raft-stereo-small-vpp-synth.md``: the weights card (data, steps, hyper-parameters,
  validation curve from ``val.csv``, the file's sha256, then ``--evaluation`` / ``--notes``),
  also written to ``docs/weights.md`` in a checkout;

and puts the file's sha256 into ``vpp4dc_torch/pretrained.py``. The checkpoint is read with
``torch.load(weights_only=True)``; nothing in the run folder is changed.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
from pathlib import Path

import torch
from safetensors.torch import save_file

REPO = Path(__file__).resolve().parents[3]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("--checkpoint", default=None, help="file in RUN/checkpoints (default: the latest)")
    ap.add_argument("--evaluation", type=Path, default=None, help="markdown appended as the card's evaluation")
    ap.add_argument("--notes", type=Path, default=None, help="markdown appended at the end of the card")
    args = ap.parse_args(argv)

    from vpp4dc_torch import pretrained

    from vpp4dc.io import file_sha256

    entry = pretrained.get_weights("raft-stereo", "vpp-synth")
    name = Path(entry.file).stem

    cfg = json.loads((args.run / "config.json").read_text())
    # local paths (warm-start checkpoint, data folder) stay on the machine that trained: file names only
    for key in ("init_weights", "data"):
        if cfg.get(key) and cfg[key] != "procedural":
            cfg[key] = Path(cfg[key]).name
    ckpts = sorted((args.run / "checkpoints").glob("step_*.pt"))
    ckpt = args.run / "checkpoints" / args.checkpoint if args.checkpoint else ckpts[-1]
    state = torch.load(ckpt, map_location="cpu", weights_only=True)
    step = int(state["step"])
    model = {k: (v.half() if v.is_floating_point() else v).clone().contiguous() for k, v in state["model"].items()}
    params = sum(v.numel() for k, v in state["model"].items() if v.is_floating_point() and "running" not in k)
    out_dir = pretrained.WEIGHTS_DIR
    out_dir.mkdir(exist_ok=True)
    target = out_dir / f"{name}.safetensors"
    tmp = out_dir / f"{name}.tmp.safetensors"
    # one metadata key: safetensors writes several in a random order, and the file must be reproducible
    meta = {"config": cfg, "step": step, "source_sha256": file_sha256(ckpt)}
    save_file(model, str(tmp), metadata={"vpp4dc": json.dumps(meta, sort_keys=True)})
    tmp.chmod(0o644)
    tmp.replace(target)
    digest = file_sha256(target)

    pre = Path(pretrained.__file__)
    text = pre.read_text()
    text, n = re.subn(r'(file="raft-stereo-small-vpp-synth\.safetensors",\n\s+sha256=)"[^"]*",[^\n]*',
                      rf'\1"{digest}",', text)
    if n != 1:
        raise SystemExit("pretrained.py: the vpp-synth entry was not found")
    init = cfg.get("augmentation", {}).get("init", "nearest")
    text, n = re.subn(r'("init_from_hints": True,\n\s+"init": )"[a-z]+"', rf'\1"{init}"', text)
    if n != 1:
        raise SystemExit("pretrained.py: the vpp-synth options were not found")
    pre.write_text(text)

    with open(args.run / "val.csv", newline="") as f:
        val = [r for r in csv.DictReader(f) if int(float(r["step"])) <= step]
    with open(args.run / "losses.csv", newline="") as f:
        seconds = sum(float(r["seconds"]) for r in csv.DictReader(f) if int(float(r["step"])) <= step)
    aug = cfg.get("augmentation", {})
    lines = [
        "# Weights card: `raft-stereo`, `weights=\"vpp-synth\"`",
        "",
        "```python",
        "from vpp4dc.matching.registry import create_matcher",
        "matcher = create_matcher(\"raft-stereo\", weights=\"vpp-synth\")   # offline: the file ships in vpp4dc-torch",
        "```",
        "",
        "| | |",
        "|---|---|",
        f"| file | `vpp4dc_torch/weights/{target.name}` ({target.stat().st_size / 1e6:.2f} MB, float16 safetensors) |",
        f"| sha256 | `{digest}` (checked on every load) |",
        f"| network | RAFT-Stereo `{cfg['config']}` ({params / 1e6:.2f} M parameters), RGB-context form: the context "
        "encoder reads the real image, the feature encoder the virtual pair |",
        "| refinement start | " + ("the nearest interpolation of the hints (design 2, `init_from_hints=True`)"
                                  if cfg["init_from_hints"] else "zero flow") + " |",
        f"| matcher options filled in | `config={cfg['config']!r}, context_variant=True, normalize={cfg['normalize']}, "
        f"init_from_hints={cfg['init_from_hints']}, init={aug.get('init', 'nearest')!r}, iters={cfg['val_iters']}` |",
        "| training data | procedural scenes only (`vpp4dc.training.synthetic`, generated on the fly, seed "
        f"{cfg['seed']}); nothing downloaded, no real images |",
        f"| steps | {step} of a {cfg['steps']}-step one-cycle schedule"
        + (" (an unfinished run) |" if step < cfg["steps"] else " |"),
        *([f"| started from | `{Path(cfg['init_weights']).name}` (weights only; fresh optimizer and schedule; "
           "see the notes below) |"] if cfg.get("init_weights") else []),
        f"| batch, crop | {cfg['batch_size']} x {cfg['crop'][0]}x{cfg['crop'][1]} |",
        f"| iterations | {cfg['iters']} in training, {cfg['val_iters']} at inference |",
        f"| optimizer | AdamW, peak lr {cfg['lr']}, weight decay {cfg['weight_decay']}, gradient clip 1, "
        f"sequence-loss gamma {cfg['gamma']} |",
        f"| augmentation | `VPPAugmentation` defaults{' + ' + json.dumps(aug) if aug else ''} (density 0.1-20 %, "
        "scan lines, noise, outliers, patterns 1-7 px, adaptive / plain, random baseline) |",
        f"| hardware | CPU only (2-core VM, one thread), {seconds / 3600:.1f} h of training; no GPU was lent |",
        f"| command | `vpp4dc train --config {cfg['config']}{' --init-from-hints' if cfg['init_from_hints'] else ''} "
        f"--data {cfg['data']} --steps {cfg['steps']} --batch-size {cfg['batch_size']} --crop {cfg['crop'][0]} "
        f"{cfg['crop'][1]} --iters {cfg['iters']} --val-iters {cfg['val_iters']} --lr {cfg['lr']} --val-every "
        f"{cfg['val_every']} --val-samples {cfg['val_samples']} --seed {cfg['seed']}"
        + (f" --init {aug['init']}" if aug.get("init", "nearest") != "nearest" else "")
        + (f" --init-weights {Path(cfg['init_weights']).name}" if cfg.get("init_weights") else "")
        + f" --threads 1 --out runs/{args.run.name}`" + (f" (stopped at step {step})" if step < cfg["steps"] else "")
        + " |",
        "| licence | MIT, as the code (trained from scratch by this project; no third-party weights involved) |",
        "",
        f"## Validation curve (held-out procedural samples, {cfg['val_samples']} frames, {cfg['val_iters']} "
        "iterations)",
        "",
        "| step | EPE px | bad-3 % | interpolated hints: EPE px | bad-3 % |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in val:
        lines.append(f"| {int(float(r['step']))} | {float(r['epe']):.3f} | {float(r['bad3']):.2f} | "
                     f"{float(r['init_epe']):.3f} | {float(r['init_bad3']):.2f} |")
    for extra in (args.evaluation, args.notes):
        if extra is not None:
            lines += ["", extra.read_text().rstrip()]
    card = out_dir / f"{name}.md"
    card.write_text("\n".join(lines) + "\n")
    docs = REPO / "docs" / "weights.md"   # the same card on the documentation site
    if docs.parent.is_dir():
        docs.write_text(card.read_text())
    print(json.dumps({"weights": str(target), "sha256": digest, "step": step, "card": str(card)}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
