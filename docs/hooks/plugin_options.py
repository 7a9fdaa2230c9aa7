"""mkdocs hook: replace ``<!-- plugin-options -->`` with the options of every registered plugin.

The tables are generated at build time from the registry (what is installed) and from each
implementing class's ``__init__`` signature (or attrs fields) and its Google-style ``Args:`` /
``Attributes:`` docstring, read statically with griffe: torch and onnxruntime are never
imported, and the tables cannot drift from the code.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import re
import textwrap
from typing import Any

MARKER = "<!-- plugin-options -->"
SEARCH_PATHS = [".", "plugins/vpp4dc-torch", "plugins/vpp4dc-onnx", "contrib/vpp4dc-census"]
#: Packages with API pages: classes elsewhere (contrib, third parties) are named, not linked.
DOCUMENTED = ("vpp4dc", "vpp4dc_torch", "vpp4dc_onnx")


def implementing_class(factory: Any) -> str | None:
    """``module.Class`` that ``factory`` builds: the class itself, or the class its ``return``
    statement calls (imported in the function or at module level). None if not found."""
    if inspect.isclass(factory):
        return f"{factory.__module__}.{factory.__qualname__}"
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(factory)))
    except (OSError, TypeError, SyntaxError):
        return None
    local: dict[str, str] = {}
    returned: str | None = None
    package = factory.__module__.rpartition(".")[0] if not hasattr(
        importlib.import_module(factory.__module__), "__path__") else factory.__module__
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join([package, *([base] if base else [])])
            for alias in node.names:
                local[alias.asname or alias.name] = f"{base}.{alias.name}"
        if isinstance(node, ast.Return) and isinstance(node.value, ast.Call) and isinstance(node.value.func, ast.Name):
            returned = node.value.func.id
    if returned is None:
        return None
    if returned in local:
        return local[returned]
    obj = getattr(importlib.import_module(factory.__module__), returned, None)
    return f"{obj.__module__}.{obj.__qualname__}" if inspect.isclass(obj) else None


def _described(obj: Any) -> dict[str, str]:
    """Parameter / attribute descriptions from a griffe object's Google-style docstring."""
    out: dict[str, str] = {}
    if obj is None or obj.docstring is None:
        return out
    for section in obj.docstring.parse("google"):
        if section.kind.value in ("parameters", "attributes", "other parameters"):
            for item in section.value:
                out.setdefault(item.name, " ".join(item.description.split()))
    return out


def _attrs_default(value: str | None) -> str:
    """The default of an attrs field from its source expression (``attrs.field(default=...)``)."""
    if value is None:
        return "required"
    if "field(" not in value:
        return value
    call = ast.parse(value, mode="eval").body
    for kw in getattr(call, "keywords", []):
        if kw.arg == "default":
            return ast.unparse(kw.value)
        if kw.arg == "factory":
            return f"{ast.unparse(kw.value)}()"
    return "required"


def class_options(path: str) -> tuple[Any, list[tuple[str, str, str, str]]]:
    """The griffe class at ``path`` and its options: (name, type, default, description)."""
    import griffe

    module, _, name = path.rpartition(".")
    loader = griffe.GriffeLoader(search_paths=SEARCH_PATHS)
    cls = loader.load(module)[name]
    docs = _described(cls)
    rows: list[tuple[str, str, str, str]] = []
    init = cls.members.get("__init__")
    if init is not None:
        docs |= {k: v for k, v in _described(init).items() if k not in docs}
        for p in init.parameters:
            if p.name == "self" or p.kind.value in ("variadic positional", "variadic keyword"):
                continue
            default = "required" if p.default is None else str(p.default)
            rows.append((p.name, str(p.annotation or ""), default, docs.get(p.name, "")))
    else:
        for attr in cls.attributes.values():
            if attr.name.startswith("_") or attr.annotation is None or "ClassVar" in str(attr.annotation):
                continue
            rows.append((attr.name, str(attr.annotation), _attrs_default(attr.value and str(attr.value)),
                         docs.get(attr.name, "")))
    return cls, rows


ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const):`~?([^`]+)`")


def _code(text: str) -> str:
    """A table cell in backticks (a pipe inside a code span does not split a cell)."""
    return "`" + text.replace("\n", " ") + "`"


def _prose(text: str) -> str:
    """A description for a table cell: Sphinx roles as plain code, bare pipes escaped."""
    text = ROLE.sub(lambda m: f"`{m.group(1).rsplit('.', 1)[-1] if m.group(0).count('~') else m.group(1)}`", text)
    parts = text.replace("\n", " ").split("`")
    return "`".join(p if i % 2 else p.replace("|", "\\|") for i, p in enumerate(parts))


def options_markdown() -> str:
    """One section per registered matcher, pattern and baseline, with its options table."""
    from vpp4dc.matching.registry import broken_plugins, list_baselines, list_matchers, list_patterns

    parts: list[str] = []
    for kind, entries in (("Matchers", list_matchers()), ("Patterns", list_patterns()), ("Baselines", list_baselines())):
        parts.append(f"## {kind}\n")
        for entry in sorted(entries, key=lambda e: e.name):
            path = implementing_class(entry.factory)
            parts.append(f"### `{entry.name}`\n")
            parts.append(f"{entry.description} (distribution `{entry.distribution}` {entry.version}).\n")
            if path is None:
                parts.append("Its options could not be read statically: see the plugin's documentation.\n")
                continue
            cls, rows = class_options(path)
            ref = f"[`{cls.name}`][{path}]" if path.split(".")[0] in DOCUMENTED else f"`{path}`"
            parts.append(f"Built by {ref}; pass the options as keywords: "
                         f"`create_matcher(\"{entry.name}\", option=value)` (or `--matcher-options` JSON).\n"
                         if kind == "Matchers" else f"Built by {ref}.\n")
            if not rows:
                parts.append("No options.\n")
                continue
            parts.append("| option | type | default | meaning |\n|---|---|---|---|")
            for name, annotation, default, text in rows:
                parts.append(f"| `{name}` | {_code(annotation)} | {_code(default)} | {_prose(text)} |")
            parts.append("")
    broken = broken_plugins()
    if broken:
        parts.append("## Plugins that failed to load while this page was built\n")
        parts.extend(f"- `{b.plugin}` ({b.distribution}): {b.error}" for b in broken)
    return "\n".join(parts) + "\n"


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """mkdocs event: expand the marker on the page that has it."""
    if MARKER not in markdown:
        return markdown
    return markdown.replace(MARKER, options_markdown())
