"""Ship ``vpp4dc train`` checkpoints as packaged weights (a tag of ``vpp4dc_torch.pretrained``).

    python plugins/vpp4dc-torch/tools/ship_weights.py RUN_DIR [--name vpp-synth] [--checkpoint step_004000.pt] \\
        [--evaluation EVAL.md] [--notes NOTES.md]
    python plugins/vpp4dc-torch/tools/ship_weights.py RUN_A RUN_B --name vpp-synth-v2 \\
        --average-from 750 --until 4000 [--evaluation EVAL.md] [--notes NOTES.md]

The tag's entry (file name, matcher options) must already be in ``pretrained.py``; its options
are checked against the run's config. The weights are one checkpoint (``--checkpoint``, default
the latest) or the uniform mean (``vpp4dc_torch.averaging``) of every checkpoint from step
``--average-from`` to ``--until`` of every run given (runs of one recipe that differ only in
their seed). Writes, inside ``vpp4dc_torch/weights/``:

- ``<file>.safetensors``: the state dict in float16 (safetensors, metadata ``vpp4dc``: JSON of
  the run config, the steps and the source checkpoints' sha256; byte-reproducible from them);
- ``<file>.md``: the weights card (data, steps, hyper-parameters, the ``vpp4dc train`` command
  of every run, validation curves from ``val.csv``, the file's sha256, then ``--evaluation`` /
  ``--notes``);

puts the file's sha256 into ``pretrained.py`` and rewrites ``docs/weights.md`` (every card,
``pretrained.cards_page``) in a checkout. Checkpoints are read with
``torch.load(weights_only=True)``; nothing in the run folders is changed.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import shlex
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file

REPO = Path(__file__).resolve().parents[3]


def step_of(path: Path) -> int:
    """The step of a run's ``step_NNNNNN.pt``."""
    return int(path.stem.split("_")[1])


def public_config(cfg: dict[str, Any]) -> dict[str, Any]:
    """The run config with local paths (warm start, data folder) reduced to file names."""
    out = dict(cfg)
    for key in ("init_weights", "data"):
        if out.get(key) and out[key] != "procedural":
            out[key] = Path(out[key]).name
    return out


def check_options(entry: Any, cfg: dict[str, Any]) -> None:
    """Stop when the registry entry's options do not describe the runs' network."""
    init = cfg.get("augmentation", {}).get("init", "nearest")
    wanted = {"config": cfg["config"], "normalize": cfg["normalize"], "init_from_hints": cfg["init_from_hints"]}
    bad = {k: (entry.options.get(k), v) for k, v in wanted.items() if entry.options.get(k) != v}
    if init != "mixed" and entry.options.get("init") != init:
        bad["init"] = (entry.options.get("init"), init)
    if init == "mixed" and entry.options.get("init") not in ("nearest", "linear"):
        bad["init"] = (entry.options.get("init"), "nearest or linear (trained with both)")
    if bad:
        raise SystemExit(f"pretrained.py: the {entry.name!r} entry's options do not fit the run: "
                         + ", ".join(f"{k}={a!r} (run: {b})" for k, (a, b) in bad.items()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", type=Path, nargs="+", help="run folder(s) of one recipe")
    ap.add_argument("--name", default="vpp-synth", help="the tag (its entry must be in pretrained.py)")
    ap.add_argument("--checkpoint", default=None, help="file in RUN/checkpoints (one run; default: the latest)")
    ap.add_argument("--average-from", type=int, default=None, help="average every checkpoint from this step ...")
    ap.add_argument("--until", type=int, default=None, help="... to this one (default: the last of every run)")
    ap.add_argument("--evaluation", type=Path, default=None, help="markdown appended as the card's evaluation")
    ap.add_argument("--notes", type=Path, default=None, help="markdown appended at the end of the card")
    args = ap.parse_args(argv)

    from vpp4dc_torch import pretrained
    from vpp4dc_torch.averaging import average_checkpoints
    from vpp4dc_torch.cli_train import train_command
    from vpp4dc_torch.train import TrainConfig

    from vpp4dc.io import file_sha256

    matches = [w for w in pretrained.list_weights() if w.name == args.name]
    if len(matches) != 1:
        raise SystemExit(f"pretrained.py: no single entry {args.name!r}; add it first (file name, options)")
    entry = matches[0]
    cfgs = [json.loads((run / "config.json").read_text()) for run in args.runs]
    base = {k: v for k, v in cfgs[0].items() if k != "seed"}
    for run, cfg in zip(args.runs, cfgs):
        if {k: v for k, v in cfg.items() if k != "seed"} != base:
            raise SystemExit(f"{run}: another recipe than {args.runs[0]} (runs may differ only in their seed)")
    cfg = public_config(cfgs[0])
    check_options(entry, cfg)

    if args.average_from is None:
        if len(args.runs) != 1:
            raise SystemExit("several runs: give --average-from (and --until)")
        found = sorted((args.runs[0] / "checkpoints").glob("step_*.pt"))
        ckpts = [args.runs[0] / "checkpoints" / args.checkpoint] if args.checkpoint else found[-1:]
    else:
        ckpts = []
        for run in args.runs:
            steps = {step_of(p): p for p in (run / "checkpoints").glob("step_*.pt")}
            until = args.until if args.until is not None else max(steps)
            if until not in steps:
                raise SystemExit(f"{run}: no checkpoint at step {until}")
            ckpts += [steps[s] for s in sorted(steps) if args.average_from <= s <= until]
    if not ckpts or not all(p.is_file() for p in ckpts):
        raise SystemExit(f"no such checkpoint(s): {[str(p) for p in ckpts]}")
    state = average_checkpoints(ckpts)
    step = max(step_of(p) for p in ckpts)
    model = {k: (v.half() if v.is_floating_point() else v).clone().contiguous() for k, v in state.items()}
    params = sum(v.numel() for k, v in state.items() if v.is_floating_point() and "running" not in k)
    out_dir = pretrained.WEIGHTS_DIR
    out_dir.mkdir(exist_ok=True)
    target = entry.path
    tmp = out_dir / f"{target.stem}.tmp.safetensors"
    # one metadata key: safetensors writes several in a random order, and the file must be reproducible
    sources = [{"run": p.parents[1].name, "checkpoint": p.name, "sha256": file_sha256(p)} for p in ckpts]
    meta: dict[str, Any] = {"config": cfg, "step": step}
    if len(ckpts) == 1:
        meta["source_sha256"] = sources[0]["sha256"]
    else:
        meta["averaged"] = sources
        meta["seeds"] = [c["seed"] for c in cfgs]
    save_file(model, str(tmp), metadata={"vpp4dc": json.dumps(meta, sort_keys=True)})
    tmp.chmod(0o644)
    tmp.replace(target)
    digest = file_sha256(target)

    pre = Path(pretrained.__file__)
    text = pre.read_text()
    text, n = re.subn(rf'(file="{re.escape(entry.file)}",\n\s+sha256=)"[^"]*",[^\n]*', rf'\1"{digest}",', text)
    if n != 1:
        raise SystemExit(f"pretrained.py: the {entry.name} entry (file={entry.file!r}) was not found")
    pre.write_text(text)

    # the steps of each run's checkpoints that went into the weights: (first, last)
    span: dict[Path, tuple[int, int]] = {}
    for run in args.runs:
        steps_here = [step_of(p) for p in ckpts if p.parents[1] == run]
        span[run] = (min(steps_here), max(steps_here))
    seconds, curves = 0.0, []
    for run, c in zip(args.runs, cfgs):
        last = span[run][1]
        with open(run / "val.csv", newline="") as f:
            curves.append((c["seed"], [r for r in csv.DictReader(f) if int(float(r["step"])) <= last]))
        with open(run / "losses.csv", newline="") as f:
            seconds += sum(float(r["seconds"]) for r in csv.DictReader(f) if int(float(r["step"])) <= last)
    optimizer_steps = sum(last for _, last in span.values())
    aug = cfg.get("augmentation", {})
    opts = ", ".join(f"{k}={v!r}" for k, v in entry.options.items())
    start = {"nearest": "the nearest interpolation", "linear": "the linear interpolation"}.get(
        str(entry.options.get("init")), "the interpolation")
    if len(ckpts) == 1:
        steps_line = (f"| steps | {step} of a {cfg['steps']}-step one-cycle schedule"
                      + (" (an unfinished run) |" if step < cfg["steps"] else " |"))
    else:
        spans = ", ".join(f"{span[run][0]}-{span[run][1]} of seed {c['seed']}"
                          for run, c in zip(args.runs, cfgs))
        steps_line = (f"| weights | the uniform mean of {len(ckpts)} checkpoints (`vpp4dc_torch.averaging`), every "
                      f"{cfg['checkpoint_every']} steps: steps {spans}; each run of a {cfg['steps']}-step "
                      "one-cycle schedule" + (" (unfinished runs)" if step < cfg["steps"] else "") + " |")
    commands = [shlex.join(["vpp4dc", "train", *train_command(TrainConfig.from_json({**cfg, "seed": c["seed"]}),
                                                             f"runs/{run.name}"), "--threads", "1"])
                for run, c in zip(args.runs, cfgs)]
    lines = [
        f"# Weights card: `{entry.matcher}`, `weights=\"{entry.name}\"`",
        "",
        "```python",
        "from vpp4dc.matching.registry import create_matcher",
        f"matcher = create_matcher(\"{entry.matcher}\", weights=\"{entry.name}\")   # offline: the file ships in vpp4dc-torch",
        "```",
        "",
        "| | |",
        "|---|---|",
        f"| file | `vpp4dc_torch/weights/{target.name}` ({target.stat().st_size / 1e6:.2f} MB, float16 safetensors) |",
        f"| sha256 | `{digest}` (checked on every load) |",
        f"| network | RAFT-Stereo `{cfg['config']}` ({params / 1e6:.2f} M parameters), RGB-context form: the context "
        "encoder reads the real image, the feature encoder the virtual pair |",
        "| refinement start | " + (f"{start} of the hints (design 2, `init_from_hints=True`)"
                                  if cfg["init_from_hints"] else "zero flow") + " |",
        f"| matcher options filled in | `{opts}` |",
        "| training data | procedural scenes only (`vpp4dc.training.synthetic`, generated on the fly, seed "
        f"{', '.join(str(c['seed']) for c in cfgs)}); nothing downloaded, no real images |",
        steps_line,
        f"| optimizer steps, samples | {optimizer_steps} steps, {optimizer_steps * cfg['batch_size']} samples of "
        f"{cfg['crop'][0]}x{cfg['crop'][1]} in these runs"
        + (" (plus those of the weights they started from)" if cfg.get("init_weights") else "") + " |",
        *([f"| started from | `{cfg['init_weights']}` (weights only"
           + (", the tensors that fit" if cfg.get("init_partial") else "")
           + "; fresh optimizer and schedule; see the notes below) |"] if cfg.get("init_weights") else []),
        *([f"| frozen | the parameters under `{'`, `'.join(cfg['freeze'])}` keep the warm start's values |"]
          if cfg.get("freeze") else []),
        f"| batch, crop | {cfg['batch_size']} x {cfg['crop'][0]}x{cfg['crop'][1]} |",
        f"| iterations | {cfg['iters']} in training, {entry.options.get('iters', cfg['val_iters'])} at inference |",
        f"| optimizer | AdamW, peak lr {cfg['lr']}, weight decay {cfg['weight_decay']}, gradient clip 1, "
        f"sequence-loss gamma {cfg['gamma']}"
        + (f", relative-error weight {cfg['relative_weight']}" if cfg.get("relative_weight") else "") + " |",
        f"| augmentation | `VPPAugmentation` defaults{' + ' + json.dumps(aug) if aug else ''} (scan lines, noise, "
        "outliers, patterns 1-7 px, adaptive / plain, random baseline) |",
        f"| hardware | CPU only (2-core VM, one thread per run), {seconds / 3600:.1f} h of training; no GPU was lent |",
        *[f"| command{'' if len(commands) == 1 else ' (seed ' + str(c['seed']) + ')'} | `{cmd}`"
          + (f" (stopped at step {span[run][1]})" if span[run][1] < cfg["steps"] else "") + " |"
          for cmd, c, run in zip(commands, cfgs, args.runs)],
        *([f"| averaged | `python plugins/vpp4dc-torch/tools/ship_weights.py "
           f"{' '.join('runs/' + r.name for r in args.runs)} --name {entry.name} --average-from {args.average_from}"
           + (f" --until {args.until}" if args.until is not None else "")
           + "` (the mean: `vpp4dc_torch.averaging.average_checkpoints`) |"] if len(ckpts) > 1 else []),
        "| licence | MIT, as the code (trained from scratch by this project; no third-party weights involved) |",
    ]
    for seed, val in curves:
        lines += ["", f"## Validation curve (held-out procedural samples, {cfg['val_samples']} frames, "
                      f"{cfg['val_iters']} iterations{'' if len(curves) == 1 else ', the run of seed ' + str(seed)})",
                  "",
                  "| step | EPE px | bad-3 % | interpolated hints: EPE px | bad-3 % |",
                  "|---:|---:|---:|---:|---:|"]
        for r in val:
            lines.append(f"| {int(float(r['step']))} | {float(r['epe']):.3f} | {float(r['bad3']):.2f} | "
                         f"{float(r['init_epe']):.3f} | {float(r['init_bad3']):.2f} |")
    for extra in (args.evaluation, args.notes):
        if extra is not None:
            lines += ["", extra.read_text().rstrip()]
    entry.card.write_text("\n".join(lines) + "\n")
    docs = REPO / "docs" / "weights.md"   # every card on the documentation site
    if docs.parent.is_dir():
        docs.write_text(pretrained.cards_page())
    print(json.dumps({"weights": str(target), "sha256": digest, "step": step, "checkpoints": len(ckpts),
                      "card": str(entry.card)}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
