"""Depth completion with a network trained by ``vpp4dc train`` (both designs, init from hints included).

Through the pipeline, a trained model is a ``raft-stereo`` matcher (``config`` and
``normalize`` from the run's config.json, ``context_variant=True``, and for design 2
``init_from_hints=True``: the pipeline then hands it the hints, ``info.uses_hints``), e.g.
``vpp4dc eval --method vpp:raft-stereo:adaptive`` with those matcher options.
:class:`TrainedCompleter` runs either design end to end exactly the way training saw its samples: hints
``d = b·f / z``, the virtual pair from :class:`~vpp4dc.projection.projector.VirtualPatternProjector`
(``pad=False``, width and height padded on the left / bottom to multiples of 32), the RGB as
context, the nearest interpolation of the hints as the initial disparity, ``z = b·f / d`` back.

>>> c = TrainedCompleter.from_run("runs/design2")                       # doctest: +SKIP
>>> depth = c.complete(rgb, sparse_depth, K, baseline=0.54)            # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.errors import InputError, MissingFileError
from vpp4dc.geometry.hints import Hints
from vpp4dc.projection.pattern import AdaptivePattern, Pattern
from vpp4dc.projection.projector import VirtualPatternProjector
from vpp4dc.validation import as_depth_map, as_image

from .common import load_into, load_state_dict, resolve_device
from .raft_stereo import RAFTStereo
from .train import TrainConfig, _prepare

__all__ = ["TrainedCompleter"]


class TrainedCompleter:
    """A trained run's network as a depth-completion method.

    Args:
        config: the run's :class:`~vpp4dc_torch.train.TrainConfig`.
        state: the network's state dict.
        pattern: the pattern painted at inference (default: adaptive 5×5, the paper's).
        iters: GRU iterations (default: the run's ``val_iters``).
        device: ``"cpu"``, ``"cuda"`` or None (CUDA when available).
        seed: seed of the pattern's random values.
    """

    divisor = 32

    def __init__(self, config: TrainConfig, state: dict[str, torch.Tensor], *, pattern: Pattern | None = None,
                 iters: int | None = None, device: str | None = None, seed: int = 0) -> None:
        self.config = config
        self.device = resolve_device(device)
        self.model = RAFTStereo(config.config, corr="reg")
        load_into(self.model, {k: (v.float() if v.is_floating_point() else v) for k, v in state.items()},
                  network=config.matcher, source=f"({config.config})")
        self.model.eval().to(self.device)
        self.pattern = pattern if pattern is not None else AdaptivePattern(patch_size=5)
        self.iters = int(iters if iters is not None else config.val_iters)
        self.seed = int(seed)

    @classmethod
    def from_run(cls, run_dir: str | os.PathLike[str], *, checkpoint: str | os.PathLike[str] | None = None,
                 **options: Any) -> TrainedCompleter:
        """Load a run folder: its exported weights, or ``checkpoint`` (a path, or ``"latest"``)."""
        run = Path(os.fspath(run_dir))
        cfg_path = run / "config.json"
        if not cfg_path.is_file():
            raise MissingFileError(f"{cfg_path}: not a vpp4dc train run (no config.json)")
        cfg = TrainConfig.from_json(json.loads(cfg_path.read_text()))
        if checkpoint == "latest":
            found = sorted((run / "checkpoints").glob("step_*.pt"))
            if not found:
                raise MissingFileError(f"{run / 'checkpoints'}: no checkpoint yet")
            checkpoint = found[-1]
        if checkpoint is not None:
            state = load_state_dict(checkpoint, network=cfg.matcher, where="vpp4dc train")
        else:
            weights = [p for p in (run / "model.safetensors", run / "model.pt") if p.is_file()]
            if not weights:
                raise MissingFileError(f"{run}: no exported weights (model.safetensors / model.pt): the run has "
                                       "not finished; pass checkpoint='latest'")
            state = load_state_dict(weights[0], network=cfg.matcher, where="vpp4dc train")
        return cls(cfg, state, **options)

    @torch.no_grad()
    def complete_disparity(self, image: Any, hint_disparity: NDArray[np.floating]) -> NDArray[np.float32]:
        """Dense disparity ``(H, W)`` px from ``image`` ``(H, W, 3)`` and a hint disparity map (0 = none)."""
        img = as_image(image, "image")
        if img.shape[2] == 1:
            img = np.repeat(img, 3, axis=2)
        hints_map = np.asarray(hint_disparity, dtype=np.float32)
        if hints_map.shape != img.shape[:2]:
            raise InputError(f"hints {hints_map.shape} and image {img.shape[:2]} differ in shape")
        hints = Hints.from_disparity_map(hints_map)
        if len(hints) == 0:
            raise InputError("no hint (the sparse map is all zero)")
        rng = np.random.default_rng(self.seed)
        pair = VirtualPatternProjector(pad=False).project(hints, self.pattern, img, rng, divisor=self.divisor)
        left, right = pair.left, pair.right
        if left.shape[2] == 1:
            left, right = np.repeat(left, 3, axis=2), np.repeat(right, 3, axis=2)
        interp = linear_interpolation if self.config.augmentation.get("init") == "linear" else nearest_interpolation
        init = pair.pad(interp(np.where(hints_map > 0, hints_map, 0)), mode="edge")
        context = pair.pad(img, mode="edge")

        def t(a: NDArray) -> torch.Tensor:
            a = a if a.ndim == 3 else a[:, :, None]
            return torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1), dtype=np.float32))[None].to(self.device)

        n = self.config.normalize
        _, flow_up = self.model(_prepare(t(left), n), _prepare(t(right), n), iters=self.iters,
                                context=_prepare(t(context), n),
                                init_disparity=t(init) if self.config.init_from_hints else None)
        disp = -flow_up[0, 0].float().cpu().numpy()
        return np.ascontiguousarray(pair.crop(disp), dtype=np.float32)

    def complete(self, image: Any, sparse_depth: Any, intrinsics: Intrinsics, baseline: float) -> NDArray[np.float32]:
        """Dense depth ``(H, W)`` float32 metres from RGB + sparse depth (0 = none) with a virtual
        ``baseline`` in metres (right-hand rig, focal ``fx``). Pixels with a non-positive
        disparity take the nearest positive estimate."""
        if not (baseline > 0 and np.isfinite(baseline)):
            raise InputError(f"baseline: a finite number of metres > 0, got {baseline!r}")
        depth = as_depth_map(sparse_depth, "sparse_depth")
        bf = float(baseline) * float(intrinsics.fx)
        hint = np.zeros(depth.shape, dtype=np.float64)
        v = depth > 0
        hint[v] = bf / depth[v].astype(np.float64)
        disp = self.complete_disparity(image, hint)
        ok = np.isfinite(disp) & (disp > 0)
        if not ok.any():
            raise InputError("the network gave no positive disparity")
        if not ok.all():
            disp = nearest_interpolation(np.where(ok, disp, 0).astype(np.float32))
        return (bf / disp.astype(np.float64)).astype(np.float32)
