"""Documentation checks: every hook specification is documented (as datasette does)."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest

from vpp4dc.matching import hookspecs

DOCS = Path(__file__).resolve().parents[1] / "docs"
HOOKS = [name for name, fn in inspect.getmembers(hookspecs, inspect.isfunction) if name.startswith("register_")]


def test_there_are_hooks():
    assert {"register_matchers", "register_patterns", "register_baselines", "register_commands"} <= set(HOOKS)


@pytest.mark.parametrize("hook", HOOKS)
def test_every_hookspec_is_documented(hook):
    text = (DOCS / "plugins.md").read_text()
    assert f"`{hook}(" in text, f"docs/plugins.md does not document the hook {hook}"
    assert inspect.getdoc(getattr(hookspecs, hook)), f"hookspecs.{hook} has no docstring"


def test_docs_index_links_exist():
    import re

    index = (DOCS / "index.md").read_text()
    for target in re.findall(r"\]\(([^)#]+)\)", index):
        assert (DOCS / target).resolve().exists(), f"docs/index.md links to a missing file: {target}"
