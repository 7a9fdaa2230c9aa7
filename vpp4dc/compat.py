"""Old module paths of vpp4dc 0.1 (before the stage subpackages), deprecated for one release.

``import vpp4dc.pipeline`` still works and is the very module ``vpp4dc.completion.pipeline``
(the same objects, so ``isinstance`` and monkey-patching behave), with a
`DeprecationWarning` naming the new path. `MOVED` is the whole table; new code
imports the new paths or the top-level API (``from vpp4dc import Pipeline, ...``).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType
from typing import Sequence

#: old module path -> new module path
MOVED: dict[str, str] = {
    "vpp4dc.augmentation": "vpp4dc.training.augmentation",
    "vpp4dc.baselines": "vpp4dc.completion.baselines",
    "vpp4dc.batch": "vpp4dc.runs.folder",
    "vpp4dc.camera": "vpp4dc.geometry.camera",
    "vpp4dc.datasets.stereo": "vpp4dc.training.stereo_datasets",
    "vpp4dc.default_plugins": "vpp4dc.matching.default_plugins",
    "vpp4dc.executors": "vpp4dc.runs.executors",
    "vpp4dc.executors.base": "vpp4dc.runs.executors.base",
    "vpp4dc.executors.local": "vpp4dc.runs.executors.local",
    "vpp4dc.executors.processes": "vpp4dc.runs.executors.processes",
    "vpp4dc.executors.ray_executor": "vpp4dc.runs.executors.ray_executor",
    "vpp4dc.fusion": "vpp4dc.completion.fusion",
    "vpp4dc.hints": "vpp4dc.geometry.hints",
    "vpp4dc.hookspecs": "vpp4dc.matching.hookspecs",
    "vpp4dc.ip_basic": "vpp4dc.completion.ip_basic",
    "vpp4dc.matcher": "vpp4dc.matching.matcher",
    "vpp4dc.metrics": "vpp4dc.evaluation.metrics",
    "vpp4dc.model_description": "vpp4dc.matching.model_description",
    "vpp4dc.pattern": "vpp4dc.projection.pattern",
    "vpp4dc.pipeline": "vpp4dc.completion.pipeline",
    "vpp4dc.plugins": "vpp4dc.matching.registry",
    "vpp4dc.projector": "vpp4dc.projection.projector",
    "vpp4dc.reference_projector": "vpp4dc.projection.reference_projector",
    "vpp4dc.report": "vpp4dc.evaluation.report",
    "vpp4dc.rig": "vpp4dc.geometry.rig",
    "vpp4dc.samples": "vpp4dc.datasets.embedded",
    "vpp4dc.sampling": "vpp4dc.datasets.hint_sampling",
    "vpp4dc.sweep": "vpp4dc.evaluation.sweep",
    "vpp4dc.synthetic": "vpp4dc.training.synthetic",
    "vpp4dc.synthetic.generator": "vpp4dc.training.synthetic.generator",
    "vpp4dc.synthetic.scene": "vpp4dc.training.synthetic.scene",
}


class _Alias(importlib.abc.Loader):
    def __init__(self, new: str) -> None:
        self.new = new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(f"{spec.name} moved to {self.new}; the old path goes away in vpp4dc 0.3",
                      DeprecationWarning, stacklevel=2)
        module = importlib.import_module(self.new)
        sys.modules[spec.name] = module
        return module

    def exec_module(self, module: ModuleType) -> None:  # already executed under its new name
        return None


class MovedModuleFinder(importlib.abc.MetaPathFinder):
    """Resolves the old module paths in `MOVED` to their new modules."""

    def find_spec(self, fullname: str, path: Sequence[str] | None = None,
                  target: ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        new = MOVED.get(fullname)
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Alias(new))


def install() -> None:
    """Put `MovedModuleFinder` on ``sys.meta_path`` (once; done by ``import vpp4dc``)."""
    if not any(isinstance(f, MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, MovedModuleFinder())
