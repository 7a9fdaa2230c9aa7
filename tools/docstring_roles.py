"""Rewrite reST docstrings (Sphinx roles, ``::`` blocks, ``====`` tables, ``>>>`` examples) as Markdown.

The API reference is rendered by mkdocstrings with Markdown docstrings; Sphinx roles such as
``:class:`X``` show up there as literal text. This tool rewrites, in the docstrings of the
given files only (code and comments are untouched):

- ``:class:`X```, ``:func:``, ``:meth:``, ``:mod:``, ``:data:``, ``:attr:``, ``:exc:``,
  ``:obj:``, ``:const:`` -> ``[`X`][full.path.X]`` (an mkdocs-autorefs cross-reference), the
  short name resolved with griffe against the enclosing class, the module's own names and
  imports, and the top-level package; ``~a.b.C`` shows ``C``, ``title <target>`` shows
  ``title``. A target that does not resolve inside the documented packages (or is missing
  from ``--inventory``) becomes plain ``` `X` ```.
- ``>>>`` examples -> fenced ``pycon`` blocks; the closing fence follows a blank line, so
  doctest still ends each expected output where it did (``--doctest-modules`` keeps working).
- a paragraph ending in ``::`` and its indented literal block -> the paragraph ending in
  ``:`` and a fenced block.
- simple ``====`` tables -> Markdown pipe tables.

Usage (from the repository root; ``--check`` only reports which files would change)::

    python tools/docstring_roles.py [--check] [--inventory build/site/objects.inv] FILE.py ...
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
import zlib
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

ROLE = re.compile(r":(?:py:)?(class|func|meth|mod|data|attr|exc|obj|const):`(~|!)?([^`<]+?)(?:\s*<([^`>]+)>)?`")
PACKAGES = ("vpp4dc", "vpp4dc_torch", "vpp4dc_onnx")
SEARCH_PATHS = [".", "plugins/vpp4dc-torch", "plugins/vpp4dc-onnx"]

Resolver = Callable[[str, str | None], str | None]


# --------------------------------------------------------------------------------------------
# roles


def convert_roles(text: str, resolve: Resolver, context: str | None = None) -> str:
    """Replace every Sphinx role in ``text``; ``resolve(target, context)`` gives the full path
    of a target (``context``: the dotted path of the documented object) or None."""

    def sub(m: re.Match[str]) -> str:
        role, mark, first, explicit = m.groups()
        target = (explicit or first).strip().rstrip("()").lstrip(".")
        title = first.strip() if explicit else (target.rsplit(".", 1)[-1] if mark == "~" else first.strip().lstrip("."))
        path = None if mark == "!" else resolve(target, context)
        return f"[`{title}`][{path}]" if path else f"`{title}`"

    return ROLE.sub(sub, text)


def griffe_resolver(inventory: set[str] | None = None) -> Resolver:
    """Resolve targets with griffe (static analysis: nothing is imported), optionally keeping only
    paths listed in an mkdocstrings inventory."""
    import griffe

    loader = griffe.GriffeLoader(search_paths=SEARCH_PATHS)
    for pkg in PACKAGES:
        try:
            loader.load(pkg)
        except Exception:  # a plugin that is not in this checkout
            continue
    loader.resolve_aliases(implicit=True, external=False)
    collection = loader.modules_collection

    def lookup(path: str) -> Any:
        head, *rest = path.split(".")
        if head not in collection.members:
            return None
        obj: Any = collection.members[head]
        for part in rest:
            try:
                obj = obj.members[part]
            except Exception:
                return None
        return obj

    def final(obj: Any) -> str | None:
        try:
            return str(obj.final_target.path if obj.is_alias else obj.path)
        except Exception:
            return None

    def resolve(target: str, context: str | None) -> str | None:
        scopes: list[str] = []
        if context:
            parts = context.split(".")
            scopes = [".".join(parts[:i]) for i in range(len(parts), 0, -1)]
        candidates = [f"{s}.{target}" for s in scopes] + [target] + [f"{p}.{target}" for p in PACKAGES]
        for cand in candidates:
            obj = lookup(cand)
            if obj is not None:
                path = final(obj)
                if path and path.split(".")[0] in PACKAGES and (inventory is None or path in inventory):
                    return path
        return None

    return resolve


def read_inventory(path: str | Path) -> set[str]:
    """The object names of a Sphinx ``objects.inv`` (version 2) as mkdocstrings writes it."""
    data = Path(path).read_bytes()
    lines = data.split(b"\n", 4)
    names = set()
    for line in zlib.decompress(lines[4]).decode("utf-8").splitlines():
        if line.strip():
            names.add(line.split(" ", 1)[0])
    return names


# --------------------------------------------------------------------------------------------
# blocks


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip(" "))


def convert_doctests(lines: list[str]) -> list[str]:
    """Wrap each run of ``>>>`` examples (with their output) in a ``pycon`` fence."""
    out: list[str] = []
    i, fenced = 0, False
    while i < len(lines):
        line = lines[i]
        if line.lstrip().startswith("```"):
            fenced = not fenced
        if fenced or not line.lstrip().startswith(">>>"):
            out.append(line)
            i += 1
            continue
        pad = " " * _indent(line)
        out.append(f"{pad}```pycon")
        while i < len(lines) and lines[i].strip():
            out.append(lines[i])
            i += 1
        out.extend(["", f"{pad}```"])  # the blank line ends doctest's expected output
    return out


def convert_literal_blocks(lines: list[str]) -> list[str]:
    """``paragraph::`` + blank + indented block -> ``paragraph:`` + a fenced block."""
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if not line.rstrip().endswith("::") or line.lstrip().startswith((">>>", "```")):
            out.append(line)
            i += 1
            continue
        base = _indent(line)
        j = i + 1
        while j < len(lines) and not lines[j].strip():
            j += 1
        if j >= len(lines) or _indent(lines[j]) <= base:
            out.append(line)
            i += 1
            continue
        block: list[str] = []
        k = j
        while k < len(lines) and (not lines[k].strip() or _indent(lines[k]) > base):
            block.append(lines[k])
            k += 1
        while block and not block[-1].strip():
            block.pop()
            k -= 1
        text = line.rstrip()[:-2].rstrip()
        if text.strip():
            out.append(text + ":")
        out.append("")
        inner = min(_indent(b) for b in block if b.strip())
        lang = "python" if any(b.strip().startswith(("from ", "import ")) for b in block) else "text"
        out.append(" " * base + f"```{lang}")
        out.extend(" " * base + b[inner:] if b.strip() else "" for b in block)
        out.append(" " * base + "```")
        i = k
    return out


def _border(line: str) -> list[tuple[int, int]] | None:
    """The column spans of a ``===  ====`` border line, or None."""
    s = line.rstrip()
    if not s.strip() or set(s.strip()) - {"=", " "} or "=" not in s:
        return None
    return [(m.start(), m.end()) for m in re.finditer(r"=+", s)]


def _cells(line: str, spans: list[tuple[int, int]]) -> list[str]:
    cells = []
    for n, (start, _end) in enumerate(spans):
        stop = spans[n + 1][0] if n + 1 < len(spans) else len(line)
        cells.append(line[start:stop].strip())
    return cells


def convert_simple_tables(lines: list[str]) -> list[str]:
    """A reST simple table (border, header, border, rows, border) -> a Markdown table."""
    out: list[str] = []
    i = 0
    while i < len(lines):
        spans = _border(lines[i])
        ends = [j for j in range(i + 2, min(len(lines), i + 200)) if _border(lines[j]) is not None][:2]
        if spans is None or len(spans) < 2 or len(ends) < 2 or ends[0] != i + 2:
            out.append(lines[i])
            i += 1
            continue
        pad = " " * _indent(lines[i])
        header = _cells(lines[i + 1], spans)
        rows: list[list[str]] = []
        for line in lines[ends[0] + 1:ends[1]]:
            cells = _cells(line, spans)
            if rows and not cells[0]:  # a continuation line
                rows[-1] = [f"{a} {b}".strip() for a, b in zip(rows[-1], cells)]
            elif line.strip():
                rows.append(cells)
        out.append(pad + "| " + " | ".join(header) + " |")
        out.append(pad + "|" + "---|" * len(header))
        out.extend(pad + "| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows)
        i = ends[1] + 1
    return out


def convert_docstring(text: str, resolve: Resolver, context: str | None = None) -> str:
    """All conversions on the raw text of one docstring."""
    lines = text.split("\n")
    lines = convert_simple_tables(lines)
    lines = convert_literal_blocks(lines)
    lines = convert_doctests(lines)
    return convert_roles("\n".join(lines), resolve, context)


# --------------------------------------------------------------------------------------------
# files


def _docstring_nodes(tree: ast.Module, module: str) -> Iterable[tuple[ast.Constant, str]]:
    """Every docstring literal of the module with the dotted path of what it documents."""

    def walk(node: Any, path: str) -> Iterable[tuple[ast.Constant, str]]:
        body = getattr(node, "body", [])
        if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                and isinstance(body[0].value.value, str):
            yield body[0].value, path
        for child in body:
            if isinstance(child, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                yield from walk(child, f"{path}.{child.name}")
            # attribute docstrings: a string right after an assignment
        for a, b in zip(body, body[1:]):
            if isinstance(a, (ast.Assign, ast.AnnAssign)) and isinstance(b, ast.Expr) \
                    and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str):
                yield b.value, path

    return walk(tree, module)


def module_name(path: Path) -> str:
    """``vpp4dc/geometry/rig.py`` -> ``vpp4dc.geometry.rig`` (plugin roots stripped)."""
    parts = list(path.with_suffix("").parts)
    for i, part in enumerate(parts):
        if part in PACKAGES:
            parts = parts[i:]
            break
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def convert_source(source: str, module: str, resolve: Resolver) -> str:
    """``source`` with every docstring converted (the literal's quotes and prefix kept)."""
    tree = ast.parse(source)
    line_starts = [0]
    for line in source.splitlines(keepends=True):
        line_starts.append(line_starts[-1] + len(line))
    edits = []
    for node, context in _docstring_nodes(tree, module):
        start = line_starts[node.lineno - 1] + _col(source, line_starts[node.lineno - 1], node.col_offset)
        end_line, end_col = node.end_lineno or node.lineno, node.end_col_offset or 0
        end = line_starts[end_line - 1] + _col(source, line_starts[end_line - 1], end_col)
        literal = source[start:end]
        m = re.match(r"(?is)([rbuf]*)(\"\"\"|'''|\"|')(.*)\2\Z", literal)
        if m is None:
            continue
        prefix, quote, inner = m.groups()
        new = convert_docstring(inner, resolve, context)
        if new != inner:
            edits.append((start, end, f"{prefix}{quote}{new}{quote}"))
    for start, end, text in sorted(edits, reverse=True):
        source = source[:start] + text + source[end:]
    return source


def _col(source: str, line_start: int, byte_col: int) -> int:
    """ast column offsets count UTF-8 bytes: the character offset in that line."""
    line = source[line_start:source.find("\n", line_start) if "\n" in source[line_start:] else len(source)]
    return len(line.encode("utf-8")[:byte_col].decode("utf-8", errors="ignore"))


def main(argv: Sequence[str] | None = None) -> int:
    """Convert the files given; with ``--check``, exit 1 when any would change."""
    p = argparse.ArgumentParser(description="rewrite reST docstrings as Markdown (see the module docstring)")
    p.add_argument("files", nargs="+", type=Path)
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if a file would change")
    p.add_argument("--inventory", default=None, help="objects.inv of a built site: link only to documented objects")
    args = p.parse_args(argv)
    resolve = griffe_resolver(read_inventory(args.inventory) if args.inventory else None)
    changed = []
    for path in args.files:
        old = path.read_text(encoding="utf-8")
        new = convert_source(old, module_name(path), resolve)
        if new != old:
            changed.append(path)
            if not args.check:
                path.write_text(new, encoding="utf-8")
    for path in changed:
        print(f"{'would change' if args.check else 'converted'} {path}")
    return 1 if args.check and changed else 0


if __name__ == "__main__":
    sys.exit(main())
