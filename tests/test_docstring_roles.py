"""tools/docstring_roles.py: reST docstrings (roles, ``::`` blocks, ``====`` tables, ``>>>``) -> Markdown."""

from __future__ import annotations

import doctest
import importlib.util
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


dr = _load("docstring_roles")
KNOWN = {"X": "pkg.mod.X", "pkg.mod.X": "pkg.mod.X", "a.b.C": "a.b.C", "C.run": "pkg.mod.C.run"}


def stub(target: str, context: str | None) -> str | None:
    return KNOWN.get(target)


needs_griffe = pytest.mark.skipif(
    importlib.util.find_spec("griffe") is None,
    reason="griffe is not installed (it comes with the docs extra: pip install -e '.[docs]')",
)


@pytest.mark.parametrize(("text", "expected"), [
    (":class:`X`", "[`X`][pkg.mod.X]"),
    (":func:`~a.b.C`", "[`C`][a.b.C]"),
    (":meth:`C.run`", "[`C.run`][pkg.mod.C.run]"),
    (":py:class:`X`", "[`X`][pkg.mod.X]"),
    (":func:`the runner <C.run>`", "[`the runner`][pkg.mod.C.run]"),
    (":data:`UNKNOWN`", "`UNKNOWN`"),
    (":class:`!X`", "`X`"),
    (":func:`X()`", "[`X()`][pkg.mod.X]"),
    ("see :mod:`a.b.C` and :class:`numpy.ndarray`.", "see [`a.b.C`][a.b.C] and `numpy.ndarray`."),
    ("no roles ``here``", "no roles ``here``"),
])
def test_roles_become_autorefs_or_code(text: str, expected: str) -> None:
    assert dr.convert_roles(text, stub) == expected


@needs_griffe
def test_griffe_resolves_short_names_against_the_module_and_its_imports() -> None:
    resolve = dr.griffe_resolver()
    # imported into the module from vpp4dc.errors: the link goes to where it is defined
    assert resolve("InputError", "vpp4dc.geometry.rig.VirtualRig") == "vpp4dc.errors.InputError"
    # a method of the enclosing class, by its short name
    assert resolve("depth_to_disparity", "vpp4dc.geometry.rig.VirtualRig.depth_to_disparity") \
        == "vpp4dc.geometry.rig.VirtualRig.depth_to_disparity"
    # a top-level public name from anywhere; a full path as written
    assert resolve("Pipeline", "vpp4dc.io") == "vpp4dc.completion.pipeline.Pipeline"
    assert resolve("vpp4dc.geometry.conversions.depth_to_disparity", None) \
        == "vpp4dc.geometry.conversions.depth_to_disparity"
    # outside the documented packages, or nothing by that name: no link
    assert resolve("numpy.ndarray", "vpp4dc.io") is None
    assert resolve("NoSuchThing", "vpp4dc.io") is None


@needs_griffe
def test_an_inventory_keeps_links_to_documented_objects_only() -> None:
    resolve = dr.griffe_resolver({"vpp4dc.errors.InputError"})
    assert resolve("InputError", "vpp4dc.geometry.rig") == "vpp4dc.errors.InputError"
    assert resolve("VirtualRig", "vpp4dc.geometry.rig") is None


DOCTEST_MODULE = '''
def double(x):
    """Twice ``x``.

    >>> double(2)
    4
    >>> [double(v) for v in (1, 2)]
    [2, 4]

    Text between the examples.

        >>> double("ab")
        'abab'
    """
    return 2 * x
'''


def _run_doctests(source: str) -> doctest.TestResults:
    module = types.ModuleType("example_module")
    exec(compile(source, "example_module", "exec"), module.__dict__)
    runner = doctest.DocTestRunner()
    for test in doctest.DocTestFinder().find(module, "example_module"):
        runner.run(test)
    return runner.summarize(verbose=False)


def test_examples_are_fenced_and_still_run_as_doctests() -> None:
    new = dr.convert_source(DOCTEST_MODULE, "example_module", stub)
    assert new.count("```pycon") == 2 and new.count("```") == 4
    before, after = _run_doctests(DOCTEST_MODULE), _run_doctests(new)
    assert before.attempted == after.attempted == 3
    assert after.failed == 0
    # a wrong expected output is still caught: the fence did not swallow the comparison
    assert _run_doctests(new.replace("[2, 4]", "[2, 5]")).failed == 1


def test_literal_blocks_become_fences() -> None:
    lines = ["Usage (from the root)::", "", "    vpp4dc demo", "    vpp4dc eval X", "", "Then more."]
    assert dr.convert_literal_blocks(lines) == [
        "Usage (from the root):", "", "```text", "vpp4dc demo", "vpp4dc eval X", "```", "", "Then more."]
    py = dr.convert_literal_blocks(["Example::", "", "    from vpp4dc import Pipeline"])
    assert py[2] == "```python"
    # "::" alone on its line disappears; a "::" not followed by an indented block stays
    assert dr.convert_literal_blocks(["::", "", "    x = 1"]) == ["", "```text", "x = 1", "```"]
    assert dr.convert_literal_blocks(["a::", "b"]) == ["a::", "b"]


def test_simple_tables_become_pipe_tables() -> None:
    lines = [
        "===========  ==============  ========",
        "direction    appears at      transform",
        "===========  ==============  ========",
        "``right``    ``(x - d, y)``  identity",
        "``left``     ``(x + d, y)``  flip",
        " " * 29 + "columns",
        "===========  ==============  ========",
        "after",
    ]
    assert dr.convert_simple_tables(lines) == [
        "| direction | appears at | transform |",
        "|---|---|---|",
        "| ``right`` | ``(x - d, y)`` | identity |",
        "| ``left`` | ``(x + d, y)`` | flip columns |",
        "after",
    ]


def test_only_docstrings_change_and_prefixes_survive() -> None:
    source = (
        'r"""Module, see :class:`X`. A backslash: \\d."""\n'
        'X = ":class:`X`"  # :class:`X` in a comment stays\n'
        "class C:\n"
        "    '''Uses :meth:`C.run`.'''\n"
        "    def run(self):\n"
        '        """Returns :class:`X`."""\n'
    )
    new = dr.convert_source(source, "pkg.mod", stub)
    assert new.splitlines() == [
        'r"""Module, see [`X`][pkg.mod.X]. A backslash: \\d."""',
        'X = ":class:`X`"  # :class:`X` in a comment stays',
        "class C:",
        "    '''Uses [`C.run`][pkg.mod.C.run].'''",
        "    def run(self):",
        '        """Returns [`X`][pkg.mod.X]."""',
    ]
    assert dr.convert_source(new, "pkg.mod", stub) == new  # idempotent


@needs_griffe
def test_check_mode_reports_without_writing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pkg = tmp_path / "vpp4dc_example"
    pkg.mkdir()
    f = pkg / "mod.py"
    f.write_text('"""See :class:`vpp4dc.errors.InputError`."""\n')
    assert dr.main(["--check", str(f)]) == 1
    assert ":class:" in f.read_text() and "would change" in capsys.readouterr().out
    assert dr.main([str(f)]) == 0
    assert f.read_text() == '"""See [`vpp4dc.errors.InputError`][vpp4dc.errors.InputError]."""\n'
    assert dr.main(["--check", str(f)]) == 0


def test_module_names_strip_plugin_roots() -> None:
    assert dr.module_name(Path("vpp4dc/geometry/rig.py")) == "vpp4dc.geometry.rig"
    assert dr.module_name(Path("plugins/vpp4dc-onnx/vpp4dc_onnx/__init__.py")) == "vpp4dc_onnx"
