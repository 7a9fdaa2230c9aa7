"""The examples in the core's docstrings run and give what they show (doctest, one case per module)."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import vpp4dc

HEAVY = {"vpp4dc.runs.executors.ray_executor",  # imports ray when used; no examples
         "vpp4dc.__main__"}  # runs the CLI when imported


def core_modules() -> list[str]:
    names = [m.name for m in pkgutil.walk_packages(vpp4dc.__path__, prefix="vpp4dc.")]
    return sorted(n for n in names if n not in HEAVY and not n.endswith("._kernels"))


def test_the_walk_finds_the_core() -> None:
    names = core_modules()
    assert "vpp4dc.completion.pipeline" in names and "vpp4dc.geometry.rig" in names and len(names) > 40


@pytest.mark.parametrize("name", core_modules())
def test_docstring_examples(name: str) -> None:
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in finder.find(module, name):
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} doctest examples failed in {name}"


def test_examples_exist() -> None:
    finder = doctest.DocTestFinder(exclude_empty=True)
    count = sum(len(t.examples) for n in core_modules() for t in finder.find(importlib.import_module(n), n))
    assert count >= 5, f"only {count} doctest examples in the core"
