"""Depth completion with a network trained by ``vpp4dc train``: the run as a registry matcher.

A run folder's network is a registry matcher (``raft-stereo`` with ``config``, ``normalize``,
``context_variant=True`` and, for design 2, ``init_from_hints=True``; or ``psmnet``), so it
completes depth through the core [`Pipeline`][vpp4dc.completion.pipeline.Pipeline] like any other
matcher (the pipeline hands it the RGB context and the hints, ``info.uses_context/uses_hints``):

```pycon
>>> matcher = matcher_from_run("runs/design2", checkpoint="latest")     # doctest: +SKIP
>>> pipe = Pipeline(rig=VirtualRig(intrinsics, baseline=0.54), matcher=matcher,
...                 pattern=AdaptivePattern(patch_size=5))               # doctest: +SKIP
>>> depth = pipe.complete(rgb, sparse_depth).depth                      # doctest: +SKIP

```

[`run_matcher`][vpp4dc_torch.trained.run_matcher] gives the name, weights file and options without loading anything (what
``vpp4dc eval --method`` or ``vpp4dc complete --matcher-options`` need).
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpp4dc.completion.pipeline import Pipeline
from vpp4dc.errors import DataFileError, MissingFileError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.matching.matcher import StereoMatcher
from vpp4dc.projection.pattern import AdaptivePattern, Pattern

from .train import TrainConfig

__all__ = ["TrainedCompleter", "matcher_from_run", "run_config", "run_matcher"]


def run_config(run_dir: str | os.PathLike[str]) -> TrainConfig:
    """The [`TrainConfig`][vpp4dc_torch.train.TrainConfig] of a run folder (its ``config.json``)."""
    path = Path(os.fspath(run_dir)) / "config.json"
    if not path.is_file():
        raise MissingFileError(f"{path}: not a vpp4dc train run (no config.json)")
    return TrainConfig.from_json(json.loads(path.read_text()))


def run_matcher(run_dir: str | os.PathLike[str], *, checkpoint: str | os.PathLike[str] | None = None
                ) -> tuple[str, Path, dict[str, Any]]:
    """``(matcher name, weights file, options)`` that run a training run's network.

    Args:
        run_dir: the run folder (``config.json``, ``checkpoints/``, ``model.json``).
        checkpoint: ``None``: the exported weights of a finished run (``model.json``);
            ``"latest"``: the newest ``checkpoints/step_*.pt``; or a checkpoint file.

    Raises:
        MissingFileError: not a run, no checkpoint yet, or no exported weights (unfinished run).
        DataFileError: ``model.json`` is not the JSON object ``vpp4dc train`` writes.
    """
    run = Path(os.fspath(run_dir))
    cfg = run_config(run)
    if checkpoint is None:
        described = run / "model.json"
        if not described.is_file():
            raise MissingFileError(f"{run}: no exported weights (model.json): the run has not finished; "
                                   "pass checkpoint='latest'")
        try:
            model = json.loads(described.read_text())
            name, weights, options = str(model["matcher"]), run / str(model["weights"]), dict(model["options"])
        except (ValueError, KeyError, TypeError) as exc:
            raise DataFileError(f"{described}: not the model description vpp4dc train writes ({exc})") from None
        if not weights.is_file():
            raise MissingFileError(f"{weights}: the exported weights named by {described} are missing")
        return name, weights, options
    if checkpoint == "latest":
        found = sorted((run / "checkpoints").glob("step_*.pt"))
        if not found:
            raise MissingFileError(f"{run / 'checkpoints'}: no checkpoint yet")
        checkpoint = found[-1]
    path = Path(os.fspath(checkpoint))
    if not path.is_file():
        raise MissingFileError(f"{path}: no such checkpoint")
    return cfg.matcher, path, cfg.adapter.matcher_options(cfg)


def matcher_from_run(run_dir: str | os.PathLike[str], *, checkpoint: str | os.PathLike[str] | None = None,
                     **options: Any) -> StereoMatcher:
    """A training run's network as a registry matcher (``create_matcher``), ready for a
    [`Pipeline`][vpp4dc.completion.pipeline.Pipeline].

    Args:
        run_dir: the run folder.
        checkpoint: see [`run_matcher`][vpp4dc_torch.trained.run_matcher] (default: the exported weights).
        options: matcher options that replace the run's, e.g. ``iters=4``, ``device="cpu"``.
    """
    from vpp4dc.matching.registry import create_matcher

    name, weights, run_options = run_matcher(run_dir, checkpoint=checkpoint)
    matcher: StereoMatcher = create_matcher(name, weights=str(weights), **{**run_options, **options})
    return matcher


class TrainedCompleter:
    """Deprecated: use [`matcher_from_run`][vpp4dc_torch.trained.matcher_from_run] in a [`Pipeline`][vpp4dc.completion.pipeline.Pipeline].

    Kept for one release as a thin wrapper over exactly that; ``complete`` returns the
    pipeline's ``depth``.
    """

    def __init__(self, matcher: StereoMatcher, config: TrainConfig, *, pattern: Pattern | None = None,
                 seed: int = 0) -> None:
        warnings.warn("TrainedCompleter is deprecated: use vpp4dc_torch.trained.matcher_from_run(run) as the "
                      "matcher of a vpp4dc Pipeline", DeprecationWarning, stacklevel=2)
        self.matcher, self.config = matcher, config
        self.pattern = pattern if pattern is not None else AdaptivePattern(patch_size=5)
        self.seed = int(seed)

    @property
    def model(self) -> Any:
        """The matcher's torch module."""
        return getattr(self.matcher, "model")

    @classmethod
    def from_run(cls, run_dir: str | os.PathLike[str], *, checkpoint: str | os.PathLike[str] | None = None,
                 pattern: Pattern | None = None, iters: int | None = None, device: str | None = None,
                 seed: int = 0) -> TrainedCompleter:
        """Load a run folder: its exported weights, or ``checkpoint`` (a path, or ``"latest"``)."""
        options: dict[str, Any] = {"device": device}
        if iters is not None:
            options["iters"] = iters
        matcher = matcher_from_run(run_dir, checkpoint=checkpoint, **options)
        return cls(matcher, run_config(run_dir), pattern=pattern, seed=seed)

    def complete(self, image: Any, sparse_depth: Any, intrinsics: Intrinsics, baseline: float
                 ) -> NDArray[np.float32]:
        """Dense depth ``(H, W)`` float32 metres from RGB + sparse depth (0 = none) with a virtual
        ``baseline`` in metres: ``Pipeline(...).complete(image, sparse_depth).depth``."""
        pipe = Pipeline(rig=VirtualRig(intrinsics, baseline=baseline), matcher=self.matcher,
                        pattern=self.pattern, seed=self.seed)
        return pipe.complete(image, sparse_depth).depth
