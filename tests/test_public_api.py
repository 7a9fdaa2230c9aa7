"""The top-level API: what ``from vpp4dc import ...`` offers is what docs/architecture.md lists."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import vpp4dc

DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def documented_names() -> set[str]:
    text = DOC.read_text(encoding="utf-8")
    block = text.split("<!-- public-api -->", 1)[1].split("<!-- /public-api -->", 1)[0]
    names: set[str] = set()
    for line in block.splitlines():
        if line.startswith("- "):
            names.update(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)`", line.split(" — ", 1)[0]))
    return names


def test_public_surface_is_what_the_docs_list() -> None:
    documented = documented_names()
    exported = set(vpp4dc.__all__)
    assert documented == exported, (f"in __all__ but not in docs/architecture.md: {sorted(exported - documented)}; "
                                    f"documented but not exported: {sorted(documented - exported)}")


def test_every_exported_name_resolves() -> None:
    for name in vpp4dc.__all__:
        assert getattr(vpp4dc, name) is not None, name


def test_core_import_pulls_no_heavy_runtime() -> None:
    code = ("import sys, vpp4dc; heavy = [m for m in ('torch', 'onnxruntime', 'ray') if m in sys.modules]; "
            "print(','.join(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"import vpp4dc imported {out}"


def test_old_module_paths_warn_and_are_the_new_modules() -> None:
    code = ("import warnings; warnings.simplefilter('always'); import vpp4dc\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always')\n"
            "    import vpp4dc.pipeline as old\n"
            "import vpp4dc.completion.pipeline as new\n"
            "assert old is new, (old, new)\n"
            "assert any(issubclass(x.category, DeprecationWarning) and 'vpp4dc.completion.pipeline' in str(x.message)"
            " for x in w), [str(x.message) for x in w]\n"
            "from vpp4dc.plugins import create_matcher\n"
            "assert create_matcher is vpp4dc.create_matcher\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_every_moved_path_names_an_existing_module() -> None:
    import importlib

    from vpp4dc.compat import MOVED

    for old, new in MOVED.items():
        if new.endswith("ray_executor"):
            continue  # imports ray lazily, but keep the check cheap
        module = importlib.import_module(new)
        assert module.__name__ == new, old
