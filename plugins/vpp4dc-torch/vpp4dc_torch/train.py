"""Training a VPP matcher with VPP augmentation on the fly (``vpp4dc train``).

Every sample is a function of ``(seed, stream, index)`` only ([`vpp4dc.training.augmentation.sample_rng`][vpp4dc.training.augmentation.sample_rng]):
step ``k`` trains on samples ``k·B .. k·B + B - 1`` of stream 0, validation uses samples
``0 .. N-1`` of stream 1 (procedural data) or the held-out frames (the last 10 % of a dataset
folder). With the model, optimizer, schedule, AMP scaler and torch RNG states in each checkpoint,
a resumed run continues exactly where it stopped (bit for bit on CPU).

Run folder:

```text
RUN_DIR/config.json                 the options (a resume reads them back)
RUN_DIR/checkpoints/step_XXXXXX.pt  torch.load(weights_only=True)-able, written atomically
RUN_DIR/losses.csv, losses.png      per step: loss, EPE of the network and of the hint interpolation
RUN_DIR/val.csv                     per validation: EPE / bad-3 of the network and of the interpolation
RUN_DIR/model.safetensors|model.pt  final float16 weights (common.load_state_dict reads them)
RUN_DIR/model.json                  the matcher options that run the exported weights
```
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import attrs
import numpy as np
import torch
from torch import nn

from vpp4dc.training.augmentation import (
    ProceduralSource,
    SceneCacheSource,
    StereoSource,
    TrainingSample,
    TrainingSource,
    VPPAugmentation,
    sample_rng,
)
from vpp4dc.errors import InputError, OutputError, PluginError
from vpp4dc.runs.executors.base import limit_threads

from .adapters import (
    ADAPTERS,
    PSMNET_LOSS_WEIGHTS,
    PSMNET_MAX_DISPARITY,
    TrainingAdapter,
    adapter_for,
    psmnet_loss,
    sequence_loss,
    under_prefixes,
)

__all__ = ["PSMNET_LOSS_WEIGHTS", "PSMNET_MAX_DISPARITY", "TRAINABLE", "TrainConfig", "VPPTrainingSet",
           "build_model", "export_weights", "frozen_parameters", "make_sources", "psmnet_loss", "run_model",
           "sequence_loss", "train", "training_loss", "validate_model"]

#: the registry names of the networks ``vpp4dc train`` trains (one adapter each, :mod:`vpp4dc_torch.adapters`)
TRAINABLE = tuple(ADAPTERS)
CSV_FIELDS = ("step", "loss", "epe", "init_epe", "lr", "seconds")
VAL_FIELDS = ("step", "epe", "bad3", "init_epe", "init_bad3", "frames")


def _crop(v: Any) -> tuple[int, int]:
    h, w = int(v[0]), int(v[1])
    if h < 32 or w < 32 or h % 32 or w % 32:
        raise InputError(f"crop: height and width must be multiples of 32 (>= 32), got {h} x {w}")
    return (h, w)


def _prefixes(v: Any) -> tuple[str, ...]:
    if isinstance(v, str):
        v = (v,)
    out = tuple(v)
    if not all(isinstance(x, str) and x and not x.startswith(".") and not x.endswith(".") for x in out):
        raise InputError(f"freeze: module name prefixes such as 'fnet' or 'update_block.gru08', got {v!r}")
    return out


def _positive_int(instance: Any, attribute: attrs.Attribute, value: int) -> None:
    if not isinstance(value, int) or value < 1:
        raise InputError(f"{attribute.name}: an integer >= 1, got {value!r}")


@attrs.frozen
class TrainConfig:
    """Everything a run depends on (written to ``config.json``).

    Attributes:
        matcher: the registry name of the network: ``raft-stereo`` (RGB-context form) or
            ``psmnet`` (design 3: fine-tune, typically from its KITTI 2015 weights, ``init_weights``).
        config: RAFT-Stereo's configuration (``tiny``, ``small``, ``default``; ignored for PSMNet).
        init_from_hints: design 2: start the refinement from the interpolated hints (RAFT-Stereo only).
        init_weights: local checkpoint the network starts from (weights only: the optimizer and
            schedule start fresh), e.g. PSMNet's KITTI 2015 ``.tar`` or a run's ``step_*.pt``.
        data: ``"procedural"`` (random scenes on the fly) or a folder: a scene cache
            (``scene_*.npz``) or a stereo set (SceneFlow, Middlebury, KITTI, left/right/disparity).
        steps: optimizer steps of the whole run (the schedule spans them).
        batch_size: samples per step.
        crop: ``(height, width)`` of the training crops (multiples of 32).
        lr: peak learning rate (one-cycle, linear, 1 % warm-up, as RAFT-Stereo).
        weight_decay: AdamW weight decay.
        iters: GRU iterations in training.
        val_iters: GRU iterations in validation.
        gamma: weight decay of earlier iterations in the sequence loss.
        seed: seed of every random choice (data, augmentation, initial weights).
        val_every: validate every this many steps (and before the first), 0 = never.
        val_samples: validation samples.
        checkpoint_every: save a checkpoint every this many steps (and at the end).
        keep: checkpoints kept (older ones are removed), 0 = all.
        normalize: images enter the network in [-1, 1] (else 0..1), as the matcher's ``normalize``.
        augmentation: [`vpp4dc.training.augmentation.VPPAugmentation`][vpp4dc.training.augmentation.VPPAugmentation] options (``crop`` is set from ``crop``).
        mixed_precision: autocast to float16 on CUDA (ignored on CPU).
        zero_init_head: start the flow head's last convolution at zero, so the untrained
            network predicts no update (with ``init_from_hints``: the interpolated hints).
        init_partial: with ``init_weights``, take only the tensors whose name and shape fit the
            model; the others keep their seeded initial values (e.g. a warm start of a config
            at another resolution, whose upsampling mask head differs). Listed in the log.
        relative_weight: weight of a relative term ``|d - gt| / max(gt, 1)`` added to every
            iteration's L1 in the sequence loss: it weighs far pixels (small disparities,
            where a pixel of error is metres of depth) more than plain L1 does.
        freeze: parameter name prefixes (module paths, e.g. ``("fnet", "cnet")``: RAFT-Stereo's
            feature and context encoders) left out of the optimizer: those weights stay as
            ``init_weights`` gave them for the whole run. Each must name some parameter.
    """

    matcher: str = "raft-stereo"
    config: str = "small"
    init_from_hints: bool = False
    init_weights: str | None = None
    data: str = "procedural"
    steps: int = attrs.field(default=1000, validator=_positive_int)
    batch_size: int = attrs.field(default=4, validator=_positive_int)
    crop: tuple[int, int] = attrs.field(default=(192, 256), converter=_crop)
    lr: float = 2e-4
    weight_decay: float = 1e-5
    iters: int = attrs.field(default=8, validator=_positive_int)
    val_iters: int = attrs.field(default=12, validator=_positive_int)
    gamma: float = 0.9
    seed: int = 0
    val_every: int = 0
    val_samples: int = 16
    checkpoint_every: int = 100
    keep: int = 3
    normalize: bool = True
    augmentation: dict[str, Any] = attrs.field(factory=dict)
    mixed_precision: bool = False
    zero_init_head: bool = False
    init_partial: bool = False
    relative_weight: float = 0.0
    freeze: tuple[str, ...] = attrs.field(default=(), converter=_prefixes)

    def __attrs_post_init__(self) -> None:
        self.adapter.check(self)
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise InputError(f"lr: a number > 0, got {self.lr!r}")
        if self.init_partial and not self.init_weights:
            raise InputError("init_partial: needs init_weights")
        if not (self.relative_weight >= 0 and math.isfinite(self.relative_weight)):
            raise InputError(f"relative_weight: a number >= 0, got {self.relative_weight!r}")
        if self.freeze and not self.init_weights:
            raise InputError("freeze: needs init_weights (frozen seeded weights would stay random)")
        if not (0 < self.gamma <= 1):
            raise InputError(f"gamma: in (0, 1], got {self.gamma!r}")
        if self.val_every < 0 or self.checkpoint_every < 1 or self.keep < 0 or self.val_samples < 1:
            raise InputError("val_every >= 0, checkpoint_every >= 1, keep >= 0, val_samples >= 1")
        self.make_augmentation()  # validate its options now

    @property
    def adapter(self) -> TrainingAdapter:
        """The network's training adapter ([`vpp4dc_torch.adapters.adapter_for`][vpp4dc_torch.adapters.adapter_for])."""
        return adapter_for(self.matcher)

    def make_augmentation(self) -> VPPAugmentation:
        """The [`VPPAugmentation`][vpp4dc.training.augmentation.VPPAugmentation] of ``augmentation`` with ``crop``."""
        opts = dict(self.augmentation)
        if "crop" in opts:
            raise InputError("augmentation: set the crop with crop=, not inside augmentation")
        try:
            return VPPAugmentation(crop=self.crop, **opts)
        except TypeError as exc:
            raise InputError(f"augmentation: {exc}") from None

    def to_json(self) -> dict[str, Any]:
        d = attrs.asdict(self)
        d["crop"] = list(self.crop)
        d["freeze"] = list(self.freeze)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TrainConfig:
        known = {a.name for a in attrs.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(f"config.json: unknown keys {unknown}")
        return cls(**d)


# --------------------------------------------------------------------------- data


@attrs.frozen
class _Split:
    """Frames ``start .. stop - 1`` of an indexable dataset."""

    base: Any
    start: int
    stop: int

    def __len__(self) -> int:
        return self.stop - self.start

    def __getitem__(self, i: int) -> Any:
        return self.base[self.start + int(i)]


def make_sources(data: str, crop: tuple[int, int]) -> tuple[TrainingSource, TrainingSource, str]:
    """The training and validation sources for ``data`` and a one-line description."""
    if data == "procedural":
        src = ProceduralSource(crop[0], crop[1])
        return src, src, f"procedural scenes {crop[1]}x{crop[0]} (validation: stream 1)"
    root = Path(data)
    from vpp4dc.training.synthetic import SceneCache

    if SceneCache.looks_like(root):
        base: Any = SceneCache(root)
        kind = "scene cache"
    else:
        from vpp4dc.training.stereo_datasets import open_stereo_dataset

        base = open_stereo_dataset(root)
        kind = f"{base.kind} stereo set"
    n = len(base)
    if n < 2:
        raise InputError(f"{root}: {n} frame(s); training needs at least 2 (one is held out for validation)")
    n_val = max(1, n // 10)
    train_part, val_part = _Split(base, 0, n - n_val), _Split(base, n - n_val, n)
    if kind == "scene cache":
        return SceneCacheSource(train_part), SceneCacheSource(val_part), f"{kind} {root} ({n - n_val} + {n_val} held out)"
    return (StereoSource(train_part, vertical_flip=0.5), StereoSource(val_part),
            f"{kind} {root} ({n - n_val} + {n_val} held out)")


class VPPTrainingSet(torch.utils.data.Dataset):
    """Samples ``offset .. offset + length - 1`` of ``stream``, augmented on the fly.

    Items are dicts of tensors: ``left``, ``right``, ``context`` ``(3, H, W)`` 0..255,
    ``init``, ``disparity`` ``(1, H, W)`` px and ``valid`` ``(1, H, W)`` bool. Item ``i`` depends
    on ``(seed, stream, offset + i)`` only, so any number of DataLoader workers give the same batches.
    """

    def __init__(self, source: TrainingSource, augmentation: VPPAugmentation, *, seed: int, stream: int,
                 length: int, offset: int = 0) -> None:
        self.source, self.augmentation = source, augmentation
        self.seed, self.stream, self.length, self.offset = int(seed), int(stream), int(length), int(offset)

    def __len__(self) -> int:
        return self.length

    def sample(self, i: int) -> TrainingSample:
        """Item ``i`` as the augmentation made it (its hints and what was drawn included)."""
        if not 0 <= i < self.length:
            raise IndexError(i)
        index = self.offset + int(i)
        rng = sample_rng(self.seed, index, self.stream)
        image, disparity = self.source.frame(rng, index)
        return self.augmentation(rng, image, disparity)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        s = self.sample(i)

        def chw(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))

        return {"left": chw(s.left), "right": chw(s.right), "context": chw(s.context),
                "init": torch.from_numpy(s.init)[None], "disparity": torch.from_numpy(s.disparity)[None],
                "valid": torch.from_numpy(s.valid)[None]}


def _worker_init(worker_id: int) -> None:  # samples are seeded by index; keep torch's own RNG defined too
    torch.manual_seed(torch.initial_seed() % 2**31 + worker_id)


# --------------------------------------------------------------------------- model and loss


def build_model(cfg: TrainConfig, device: torch.device) -> nn.Module:
    """The network of ``cfg`` on ``device``: seeded initial weights (``cfg.seed``), or those of ``cfg.init_weights``."""
    torch.manual_seed(cfg.seed)
    return cfg.adapter.build(cfg, device).to(device)


def frozen_parameters(model: nn.Module, prefixes: Sequence[str]) -> list[str]:
    """Stop the gradients of the parameters under ``prefixes`` (a name or a module path prefix of
    it); returns their names. Raises ``InputError`` for a prefix that names no parameter."""
    params = dict(model.named_parameters())
    for pre in prefixes:
        if not any(under_prefixes(n, (pre,)) for n in params):
            tops = sorted({n.split(".")[0] for n in params})
            raise InputError(f"freeze: {pre!r} names no parameter of the network (its modules: {tops})")
    frozen = [n for n in params if under_prefixes(n, prefixes)]
    for n in frozen:
        params[n].requires_grad_(False)
    return frozen


def freeze_bn(model: nn.Module) -> None:
    """Batch norm in eval mode (RAFT-Stereo trains with frozen batch norm)."""
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()


def run_model(model: nn.Module, batch: dict[str, torch.Tensor], cfg: TrainConfig, iters: int,
              predictions: list[torch.Tensor] | None = None) -> torch.Tensor:
    """The network's final disparity ``(B, 1, H, W)`` (positive px) for a batch.

    ``predictions`` collects what the loss reads: RAFT-Stereo's flow (negative disparity) after
    every iteration, PSMNet's three disparities ``(B, H, W)``.
    """
    return cfg.adapter.run(model, batch, cfg, iters, predictions)


def training_loss(cfg: TrainConfig, predictions: Sequence[torch.Tensor], batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """The loss of ``cfg.matcher``: [`sequence_loss`][vpp4dc_torch.adapters.sequence_loss] (RAFT-Stereo) or [`psmnet_loss`][vpp4dc_torch.adapters.psmnet_loss]."""
    return cfg.adapter.loss(cfg, predictions, batch)


def _epe(pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor) -> tuple[float, float, int]:
    v = valid.bool()
    n = int(v.sum())
    if n == 0:
        return float("nan"), float("nan"), 0
    err = (pred.float() - gt).abs()[v]
    return float(err.mean()), float((err > 3).float().mean() * 100), n


# --------------------------------------------------------------------------- run folder


def _atomic_save(obj: Any, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _checkpoints(run: Path) -> list[Path]:
    return sorted((run / "checkpoints").glob("step_*.pt"))


#: What every training checkpoint holds (see ``checkpoint()`` in :func:`train`).
CHECKPOINT_KEYS: tuple[str, ...] = ("model", "optimizer", "scheduler", "scaler", "rng", "step")


def load_resume_checkpoint(ckpts: Sequence[Path], device: torch.device,
                           say: Callable[[str], None]) -> tuple[dict[str, Any], Path]:
    """``(state, path)`` of the newest readable checkpoint among ``ckpts`` (oldest first).

    Each is read with ``torch.load(weights_only=True)`` (a pickle that would run code is
    refused, never run); one that is truncated, corrupt, a foreign pickle or lacks
    `CHECKPOINT_KEYS` is skipped with a warning naming it and the previous one is
    tried, so a run killed while a checkpoint was copied in resumes from the last good one.

    Raises:
        PluginError: no checkpoint is readable (names each file and why).
    """
    problems: list[str] = []
    for path in reversed(list(ckpts)):
        try:
            state = torch.load(path, map_location=device, weights_only=True)
        except Exception as exc:  # EOFError, RuntimeError (bad zip), UnpicklingError: refused, nothing ran
            first = (str(exc).strip().splitlines() or ["(no message)"])[0][:160]
            problem = f"{path.name}: unreadable ({type(exc).__name__}: {first})"
        else:
            missing = [k for k in CHECKPOINT_KEYS if not isinstance(state, dict) or k not in state]
            if not missing:
                if problems:
                    say(f"resume: warning: skipped {len(problems)} bad checkpoint(s) ({'; '.join(problems)}); "
                        f"resuming from {path.name}")
                return state, path
            problem = f"{path.name}: not a training checkpoint (missing {missing})"
        problems.append(problem)
    raise PluginError(f"resume: no readable checkpoint in {Path(ckpts[0]).parent}: {'; '.join(problems)}; "
                      "delete the bad files to restart from the previous one, or start a new --out")


def _rng_state() -> dict[str, Any]:
    state: dict[str, Any] = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _write_csv(path: Path, fields: Sequence[str], rows: Sequence[dict[str, Any]]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(fields))
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def _read_csv(path: Path, upto: int) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return [{k: float(v) if k != "step" else int(v) for k, v in row.items()}
                for row in csv.DictReader(fh) if int(row["step"]) <= upto]


def export_weights(model: nn.Module, run: Path) -> Path:
    """Write the final weights as float16: ``model.safetensors`` when safetensors is installed, else ``model.pt``."""
    # (clone: modules registered under two names share buffers, which safetensors refuses)
    state = {k: (v.detach().half() if v.is_floating_point() else v.detach()).cpu().clone().contiguous()
             for k, v in model.state_dict().items()}
    try:
        from safetensors.torch import save_file
    except ImportError:
        out = run / "model.pt"
        _atomic_save(state, out)
        return out
    out = run / "model.safetensors"
    tmp = run / "model.tmp.safetensors"
    save_file(state, str(tmp))
    os.replace(tmp, out)
    return out


# --------------------------------------------------------------------------- the loop


def validate_model(model: nn.Module, cfg: TrainConfig, loader: Any, device: torch.device,
                   each: Callable[[torch.Tensor, dict[str, torch.Tensor]], None] | None = None) -> dict[str, float]:
    """EPE (px) and bad-3 (%) of the network and of the interpolated hints over ``loader``'s
    batches (pixel-weighted), as ``val.csv`` records them; the model returns to training mode.
    ``each``, when given, is called with every batch's prediction ``(B, 1, H, W)`` px and the
    batch, for metrics of the same pass."""
    model.eval()
    sums = np.zeros(4)
    total = 0
    with torch.no_grad():
        for batch in loader:
            batch = {k: v.to(device) for k, v in batch.items()}
            pred = run_model(model, batch, cfg, cfg.val_iters)
            if each is not None:
                each(pred, batch)
            epe, bad3, n = _epe(pred, batch["disparity"], batch["valid"])
            iepe, ibad3, _ = _epe(batch["init"], batch["disparity"], batch["valid"])
            if n:
                sums += n * np.array([epe, bad3, iepe, ibad3])
                total += n
    model.train()
    freeze_bn(model)
    m = sums / max(total, 1)
    return {"epe": m[0], "bad3": m[1], "init_epe": m[2], "init_bad3": m[3], "frames": cfg.val_samples}


def train(cfg: TrainConfig, run_dir: str | os.PathLike[str], *, resume: bool = False, stop_after: int | None = None,
          threads: int | None = None, workers: int = 0, device: str | None = None,
          log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Train (or, with ``resume``, continue) the run in ``run_dir``; returns a summary dict.

    Args:
        cfg: the run's options (on resume, those of ``config.json`` are used and must match).
        run_dir: the run folder (created).
        resume: continue from the latest checkpoint.
        stop_after: stop (with a checkpoint) after this step, e.g. to split a run over sessions.
        threads: CPU threads of this process (torch, OpenCV, BLAS and vpp4dc's compiled
            loops: `vpp4dc.runs.executors.base.limit_threads`).
        workers: DataLoader worker processes (the batches do not depend on it).
        device: ``"cpu"``, ``"cuda"`` or None (CUDA when available).
        log: where progress lines go (default: stderr).
    """
    from .common import resolve_device

    say = log or (lambda line: print(line, file=sys.stderr, flush=True))
    if threads is not None:  # torch's, OpenCV's, BLAS's and the projector's threads
        limit_threads(int(threads))
    dev = resolve_device(device)
    run = Path(os.fspath(run_dir))
    if run.exists() and not run.is_dir():
        raise InputError(f"--out {run}: is a file, not a run folder; choose a new --out (the file is left untouched)")
    ckpts = _checkpoints(run)
    if resume:
        if not (run / "config.json").is_file():
            raise InputError(f"{run}: nothing to resume (no config.json)")
        try:
            saved = TrainConfig.from_json(json.loads((run / "config.json").read_text()))
        except (ValueError, TypeError, KeyError) as exc:  # a truncated or edited config.json
            raise InputError(f"{run / 'config.json'}: not a training config ({type(exc).__name__}: {exc})") from None
        if saved != cfg:
            diff = {k: (v, getattr(cfg, k)) for k, v in attrs.asdict(saved).items() if getattr(cfg, k) != v}
            say(f"resume: using the run's config.json (differs from the given options in {sorted(diff)})")
        cfg = saved
    elif ckpts or (run / "config.json").is_file():
        raise InputError(f"{run}: holds a run already; pass --resume to continue it or choose a new --out")
    try:
        (run / "checkpoints").mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file in the path, no permission, read-only file system
        raise OutputError(f"--out {run}: cannot create the run folder ({exc.strerror or exc})") from None
    if not resume:
        (run / "config.json").write_text(json.dumps(cfg.to_json(), indent=2) + "\n")

    aug = cfg.make_augmentation()
    train_src, val_src, described = make_sources(cfg.data, cfg.crop)
    model = build_model(cfg, dev)
    model.train()
    freeze_bn(model)
    if cfg.freeze:
        frozen = frozen_parameters(model, cfg.freeze)
        n_frozen = sum(p.numel() for p in model.parameters() if not p.requires_grad)
        say(f"freeze: {len(frozen)} tensors ({n_frozen / 1e6:.2f} M parameters) under {list(cfg.freeze)} stay fixed")
    trainable = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(trainable, lr=cfg.lr, weight_decay=cfg.weight_decay, eps=1e-8)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=cfg.steps + 100, pct_start=0.01,
                                                cycle_momentum=False, anneal_strategy="linear")
    amp = cfg.mixed_precision and dev.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=amp)
    step = 0
    if resume and ckpts:
        state, used = load_resume_checkpoint(ckpts, dev, say)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        scaler.load_state_dict(state["scaler"])
        torch.set_rng_state(state["rng"]["torch"].cpu())
        if "cuda" in state["rng"] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all([s.cpu() for s in state["rng"]["cuda"]])
        step = int(state["step"])
        say(f"resumed {run} at step {step} from {used.name}")
    rows = _read_csv(run / "losses.csv", step)
    val_rows = _read_csv(run / "val.csv", step)
    params = sum(p.numel() for p in model.parameters())
    network = cfg.adapter.describe(cfg)
    start = f"from {Path(cfg.init_weights).name}" if cfg.init_weights else "from scratch"
    say(f"training {network} ({params / 1e6:.2f} M parameters, {start}, "
        f"{'init from hints' if cfg.init_from_hints else 'zero init'}) on {described}, "
        f"{cfg.steps} steps of {cfg.batch_size} x {cfg.crop[0]}x{cfg.crop[1]}, device {dev}")

    last = cfg.steps if stop_after is None else min(cfg.steps, int(stop_after))
    b = cfg.batch_size
    data = VPPTrainingSet(train_src, aug, seed=cfg.seed, stream=0, length=max(last - step, 0) * b, offset=step * b)
    loader = torch.utils.data.DataLoader(data, batch_size=b, shuffle=False, num_workers=workers,
                                         worker_init_fn=_worker_init if workers else None,
                                         persistent_workers=False)
    val_loader = None
    if cfg.val_every:
        val_set = VPPTrainingSet(val_src, aug, seed=cfg.seed, stream=1, length=cfg.val_samples)
        val_loader = torch.utils.data.DataLoader(val_set, batch_size=b, shuffle=False, num_workers=0)

    def checkpoint() -> None:
        path = run / "checkpoints" / f"step_{step:06d}.pt"
        _atomic_save({"model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                      "scaler": scaler.state_dict(), "rng": _rng_state(), "step": step,
                      "config": json.dumps(cfg.to_json())}, path)
        if cfg.keep:
            for old in _checkpoints(run)[: -cfg.keep]:
                old.unlink()
        _write_csv(run / "losses.csv", CSV_FIELDS, rows)
        _write_csv(run / "val.csv", VAL_FIELDS, val_rows)
        plot(run, rows, val_rows, cfg)

    def validate() -> None:
        assert val_loader is not None
        m = validate_model(model, cfg, val_loader, dev)
        val_rows.append({"step": step, **m})
        say(f"val step {step}: EPE {m['epe']:.3f} px, bad-3 {m['bad3']:.1f} % "
            f"(interpolated hints: EPE {m['init_epe']:.3f} px, bad-3 {m['init_bad3']:.1f} %)")

    if val_loader is not None and step == 0 and not val_rows:
        validate()
    t_start = time.perf_counter()
    t_last = t_start
    first_step = step
    try:
        for batch in loader:
            batch = {k: v.to(dev, non_blocking=True) for k, v in batch.items()}
            preds: list[torch.Tensor] = []
            opt.zero_grad(set_to_none=True)
            final = run_model(model, batch, cfg, cfg.iters, preds)
            loss = training_loss(cfg, preds, batch)
            if not torch.isfinite(loss):
                raise InputError(f"step {step + 1}: the loss is {float(loss)}; lower --lr")
            scaler.scale(loss).backward()
            scaler.unscale_(opt)
            nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            scaler.step(opt)
            scaler.update()
            sched.step()
            step += 1
            now = time.perf_counter()
            epe, _, _ = _epe(final.detach(), batch["disparity"], batch["valid"])
            iepe, _, _ = _epe(batch["init"], batch["disparity"], batch["valid"])
            rows.append({"step": step, "loss": float(loss.detach()), "epe": epe, "init_epe": iepe,
                         "lr": sched.get_last_lr()[0], "seconds": now - t_last})
            t_last = now
            if step % 10 == 0 or step == last:
                rate = (step - first_step) / max(now - t_start, 1e-9)
                say(f"step {step}/{cfg.steps}: loss {rows[-1]['loss']:.4f}, EPE {epe:.3f} px "
                    f"(interpolation {iepe:.3f}), {rate:.2f} steps/s")
            if val_loader is not None and step % cfg.val_every == 0:
                validate()
            if step % cfg.checkpoint_every == 0 and step != last:
                checkpoint()
    except KeyboardInterrupt:
        say(f"interrupted: saving step {step}")
        checkpoint()
        raise
    if val_loader is not None and (not val_rows or val_rows[-1]["step"] != step):
        validate()
    checkpoint()
    summary: dict[str, Any] = {"run": str(run), "step": step, "steps": cfg.steps, "parameters": params,
                               "steps_per_second": (step - first_step) / max(time.perf_counter() - t_start, 1e-9)}
    if rows:
        summary["loss_first"] = rows[0]["loss"]
        summary["loss_last"] = rows[-1]["loss"]
    if val_rows:
        summary["val"] = val_rows[-1]
    if step >= cfg.steps:
        weights = export_weights(model, run)
        (run / "model.json").write_text(json.dumps({"matcher": cfg.matcher, "weights": weights.name,
                                                    "options": cfg.adapter.matcher_options(cfg)}, indent=2) + "\n")
        summary["weights"] = str(weights)
    return summary


def plot(run: Path, rows: Sequence[dict[str, Any]], val_rows: Sequence[dict[str, Any]], cfg: TrainConfig) -> None:
    """``losses.png``: the training loss (raw and smoothed), and the validation EPE of network and interpolation."""
    from .plot import plot_curves

    steps = [r["step"] for r in rows]
    loss = np.array([r["loss"] for r in rows], dtype=np.float64)
    series: dict[str, tuple[Sequence[float], Sequence[float]]] = {"loss": (steps, loss.tolist())}
    if loss.size >= 10:
        k = max(5, loss.size // 50)
        smooth = np.convolve(loss, np.ones(k) / k, mode="valid")
        series[f"loss (mean of {k})"] = (steps[k - 1:], smooth.tolist())
    if val_rows:
        series["val EPE"] = ([r["step"] for r in val_rows], [r["epe"] for r in val_rows])
        series["val EPE interpolation"] = ([r["step"] for r in val_rows], [r["init_epe"] for r in val_rows])
    plot_curves(run / "losses.png", series, title=f"{cfg.adapter.describe(cfg)}"
                f"{' init from hints' if cfg.init_from_hints else ''}: {run.name}")
