"""Check a built documentation site (``mkdocs build`` output) for what a browser would show wrong.

- literal Sphinx roles (``:class:`X```, ``:func:``, ...) in the rendered HTML: the docstrings are
  Markdown, so a role there is a docstring that was not converted (``tools/docstring_roles.py``);
- links from the home page to pages that do not exist;
- images that are referenced but missing.

Usage: ``python tools/check_site.py build/site [--allow-roles]`` (``make docs`` runs it); exit 1
on any problem (``--allow-roles`` reports the roles without failing).
"""

from __future__ import annotations

import html
import re
import sys
from pathlib import Path
from typing import Sequence
from urllib.parse import unquote, urlsplit

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const):(?:`|<code)")
HREF = re.compile(r"""<a\s[^>]*?href=["']([^"']+)["']""")
IMG = re.compile(r"""<img\s[^>]*?src=["']([^"']+)["']""")
TAG = re.compile(r"<[^>]+>")


def pages(site: Path) -> list[Path]:
    """Every HTML page of the site except mkdocs' 404 page."""
    return sorted(p for p in site.rglob("*.html") if p.name != "404.html")


def literal_roles(site: Path) -> list[str]:
    """``page: context`` for every literal Sphinx role in the rendered pages."""
    found = []
    for page in pages(site):
        text = page.read_text(encoding="utf-8")
        for m in ROLE.finditer(text):
            snippet = html.unescape(TAG.sub("", text[max(0, m.start() - 40):m.end() + 60])).replace("\n", " ")
            found.append(f"{page.relative_to(site)}: ...{snippet}...")
    return found


def local_target(page: Path, url: str, site: Path) -> Path | None:
    """The file a relative link or image source of ``page`` points to (None for external ones)."""
    parts = urlsplit(url)
    if parts.scheme or parts.netloc or url.startswith(("#", "mailto:", "data:")) or not parts.path:
        return None
    target = (page.parent / unquote(parts.path)).resolve()
    if parts.path.endswith("/") or target.is_dir():
        target = target / "index.html"
    return target


def broken_index_links(site: Path) -> list[str]:
    """Links on the home page whose target file does not exist."""
    index = site / "index.html"
    if not index.is_file():
        return ["index.html: missing"]
    text = index.read_text(encoding="utf-8")
    missing = []
    for url in HREF.findall(text):
        target = local_target(index, html.unescape(url), site)
        if target is not None and not target.exists():
            missing.append(f"index.html -> {url}")
    return missing


def missing_images(site: Path) -> list[str]:
    """``page -> src`` for every local image that is not in the site."""
    missing = []
    for page in pages(site):
        for url in IMG.findall(page.read_text(encoding="utf-8")):
            target = local_target(page, html.unescape(url), site)
            if target is not None and not target.is_file():
                missing.append(f"{page.relative_to(site)} -> {url}")
    return missing


def main(argv: Sequence[str] | None = None) -> int:
    """Check the site folder given (default ``build/site``); print every problem."""
    args = list(sys.argv[1:] if argv is None else argv)
    allow_roles = "--allow-roles" in args  # only while the docstrings are being converted
    args = [a for a in args if a != "--allow-roles"]
    site = Path(args[0] if args else "build/site")
    roles = literal_roles(site)
    if allow_roles and roles:
        print(f"warning: {len(roles)} literal Sphinx roles in the rendered HTML (allowed by --allow-roles)")
        roles = []
    problems = {
        "literal Sphinx roles (convert the docstrings with tools/docstring_roles.py)": roles,
        "links from the home page to missing pages": broken_index_links(site),
        "missing images": missing_images(site),
    }
    bad = False
    for title, items in problems.items():
        if items:
            bad = True
            print(f"{title}: {len(items)}")
            for item in items[:20]:
                print(f"  {item}")
    print("site check: " + ("FAILED" if bad else f"ok ({len(pages(site))} pages)"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
