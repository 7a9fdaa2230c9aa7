"""No module uses another module's private names (issue 15).

Every ``.py`` file of the core, the plugins, ``contrib/`` and ``benchmarks/`` is parsed with
:mod:`ast`; a violation is

* ``from X import _name`` where ``_name`` is not a module of ``X``'s own package tree
  imported from inside that package (``from vpp4dc.projection import _kernels`` in
  ``vpp4dc/projection/`` is fine, elsewhere it is not);
* ``import a._b`` / ``from a._b import c`` from outside ``a`` (a private module used
  from another package);
* ``alias._name`` where ``alias`` is bound by an import to a first-party module.

Dunder names (``__version__``) and ``from __future__`` are fine. A private name that a
module needs from another is a sign that it should be public there (or move).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def source_roots() -> dict[str, list[Path]]:
    """``{area: [folder, ...]}``: where first-party code lives (``core``, ``plugins``, ...)."""
    areas: dict[str, list[Path]] = {"core": [ROOT / "vpp4dc"]}
    areas["plugins"] = sorted(p for p in (ROOT / "plugins").glob("*") if p.is_dir())
    areas["contrib"] = [ROOT / "contrib"] if (ROOT / "contrib").is_dir() else []
    areas["benchmarks"] = [ROOT / "benchmarks"] if (ROOT / "benchmarks").is_dir() else []
    return areas


def python_files(folders: list[Path]) -> list[Path]:
    skip = {".venv", "build", "dist", "__pycache__", ".git"}
    return sorted(p for f in folders for p in f.rglob("*.py")
                  if not any(part in skip or part.endswith(".egg-info") for part in p.relative_to(ROOT).parts))


def module_name(path: Path) -> tuple[str, bool]:
    """Dotted name of ``path`` (from the outermost folder holding an ``__init__.py``) and
    whether it is a package's ``__init__``."""
    parts = [path.stem]
    folder = path.parent
    while (folder / "__init__.py").is_file():
        parts.insert(0, folder.name)
        folder = folder.parent
    is_package = parts[-1] == "__init__"
    if is_package:
        parts.pop()
    return ".".join(parts), is_package


def first_party() -> set[str]:
    """Top-level import names of the project's packages (``vpp4dc``, ``vpp4dc_torch``, ...)."""
    names = {"vpp4dc"}
    for folder in source_roots()["plugins"] + source_roots()["contrib"]:
        for init in folder.glob("*/__init__.py"):
            names.add(init.parent.name)
        for init in folder.glob("*/*/__init__.py"):
            if init.parent.parent.name not in ("tests",):
                names.add(init.parent.name)
    return names


def _resolve_from(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _inside(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _private_module_owner(dotted: str) -> str | None:
    """The package that owns the first private component of ``dotted`` (None: all public)."""
    parts = dotted.split(".")
    for i, part in enumerate(parts):
        if _is_private(part):
            return ".".join(parts[:i])
    return None


def _is_submodule(package: str, name: str, files: dict[str, Path]) -> bool:
    return f"{package}.{name}" in files


def violations(path: Path, files: dict[str, Path], ours: set[str], root: Path = ROOT) -> Iterator[str]:
    """``file:line: what`` for every use of another module's private name in ``path``
    (``files``: dotted module name -> file; ``ours``: first-party top-level names)."""
    module, is_package = module_name(path)
    here = module if is_package else module.rpartition(".")[0]
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    where = path.relative_to(root)
    aliases: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                owner = _private_module_owner(a.name)
                if owner is not None and not _inside(here, owner):
                    yield f"{where}:{node.lineno}: import {a.name} (a private module of {owner})"
                if a.name.split(".")[0] in ours:
                    aliases.add(a.asname or a.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            source = _resolve_from(node, module, is_package)
            if source == "__future__":
                continue
            owner = _private_module_owner(source)
            if owner is not None and not _inside(here, owner):
                yield f"{where}:{node.lineno}: from {source} import ... (a private module of {owner})"
            for a in node.names:
                if _is_private(a.name):
                    if _is_submodule(source, a.name, files) and _inside(here, source):
                        continue  # a private module of this package
                    yield f"{where}:{node.lineno}: from {source} import {a.name}"
                elif source.split(".")[0] in ours and _is_submodule(source, a.name, files):
                    aliases.add(a.asname or a.name)
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and _is_private(node.attr) and isinstance(node.value, ast.Name)
                and node.value.id in aliases):
            yield f"{where}:{node.lineno}: {node.value.id}.{node.attr}"


def _module_files() -> dict[str, Path]:
    files: dict[str, Path] = {}
    for folders in source_roots().values():
        for path in python_files(folders):
            files.setdefault(module_name(path)[0], path)
    for so in (ROOT / "vpp4dc").rglob("*.c"):  # compiled kernels: importable under their stem
        name, _ = module_name(so.with_suffix(".py"))
        files.setdefault(name, so)
    return files


def _area_violations(area: str) -> list[str]:
    files, ours = _module_files(), first_party()
    return [v for path in python_files(source_roots()[area]) for v in violations(path, files, ours)]


def test_the_core_uses_no_private_name_of_another_module():
    found = _area_violations("core")
    assert not found, "private names used across modules:\n" + "\n".join(found)


@pytest.mark.parametrize("area", ["plugins", "contrib", "benchmarks"])
def test_plugins_contrib_and_benchmarks_use_no_private_name_of_another_module(area: str):
    found = _area_violations(area)
    assert not found, "private names used across modules:\n" + "\n".join(found)


def test_the_checker_finds_each_kind_of_violation(tmp_path: Path):
    pkg = tmp_path / "pkg"
    for d in ("sub", "other"):
        (pkg / d).mkdir(parents=True)
    names = ("__init__.py", "a.py", "_hidden.py", "sub/__init__.py", "sub/b.py", "other/__init__.py", "other/_priv.py")
    for f in names:
        (pkg / f).write_text("")
    (pkg / "sub" / "b.py").write_text(
        "from __future__ import annotations\n"
        "from pkg.a import _helper\n"           # 2: a private name of another module
        "from pkg.a import __version__\n"       # dunder: fine
        "from pkg.other import _priv\n"         # 4: a private module of another package
        "import pkg.a as a\n"
        "x = a._cache\n"                        # 6: attribute access through a module alias
        "from pkg import _hidden\n"             # fine: a private module of an enclosing package
        "import pkg.other._priv\n"              # 8: the same private module, imported whole
        "class C:\n"
        "    def f(self):\n"
        "        return self._own\n"            # fine: not a module
    )
    (pkg / "a.py").write_text("from pkg import _hidden\nfrom . import _hidden as h\n")  # fine: own package
    files = {module_name(pkg / f)[0]: pkg / f for f in names}
    assert files["pkg.other._priv"] == pkg / "other" / "_priv.py"
    found_b = list(violations(pkg / "sub" / "b.py", files, {"pkg"}, root=tmp_path))
    assert sorted(int(v.split(":")[1]) for v in found_b) == [2, 4, 6, 8], found_b
    assert list(violations(pkg / "a.py", files, {"pkg"}, root=tmp_path)) == []


def test_no_core_function_is_longer_than_80_lines() -> None:
    """Small functions that say what they do: none in vpp4dc/ over 80 lines (the issue-15 rule)."""
    long = []
    for path in sorted((ROOT / "vpp4dc").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = (node.end_lineno or node.lineno) - node.lineno + 1
                if lines > 80:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({lines} lines)")
    assert not long, long
