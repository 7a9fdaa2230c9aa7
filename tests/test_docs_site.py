"""The documentation site: it builds with --strict, renders cleanly, and its examples run.

The site is built once per session into a temporary folder (about 10 s); the tests skip with a
reason when mkdocs is not installed (``pip install -e ".[docs]"``).
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import os
import re
import subprocess
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _load(path: Path) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module
    spec.loader.exec_module(module)
    return module


check_site = _load(ROOT / "tools" / "check_site.py")


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("mkdocs", reason="the docs extra is not installed: pip install -e '.[docs]'")
    pytest.importorskip("mkdocstrings", reason="the docs extra is not installed: pip install -e '.[docs]'")
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    return out


def test_no_literal_sphinx_roles_in_the_rendered_html(site: Path) -> None:
    found = check_site.literal_roles(site)
    assert not found, f"{len(found)} literal roles, e.g. {found[:3]}"


def test_the_role_check_finds_a_literal_role(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "index.html").write_text("<p>see :class:<code>Pipeline</code> and :func:`f`</p>")
    (tmp_path / "b.html").write_text("<p>see <a href='x'><code>Pipeline</code></a>; a::b; :param x:</p>")
    found = check_site.literal_roles(tmp_path)
    assert len(found) == 2 and all(f.startswith("a/index.html") for f in found)


def test_every_page_linked_from_the_home_page_exists(site: Path) -> None:
    text = (site / "index.html").read_text(encoding="utf-8")
    linked = {u for u in check_site.HREF.findall(text) if check_site.local_target(site / "index.html", u, site)}
    for page in ("getting-started/", "method/", "glossary/", "choosing-the-baseline/", "api/"):
        assert any(u.startswith(page) for u in linked), f"the home page does not link {page}"
    assert check_site.broken_index_links(site) == []


def test_every_referenced_image_exists(site: Path) -> None:
    assert check_site.missing_images(site) == []
    for page, image in (("index.html", "img/pipeline.png"), ("getting-started/index.html", "img/getting_started.png"),
                        ("method/index.html", "img/patterns_closeup.png"),
                        ("method/index.html", "img/occlusion_padding.png"),
                        ("choosing-the-baseline/index.html", "img/baseline_sweep.png")):
        assert image in (site / page).read_text(encoding="utf-8"), f"{page} does not show {image}"


def test_the_checks_catch_missing_pages_and_images(tmp_path: Path) -> None:
    (tmp_path / "index.html").write_text("<a href='gone/'>x</a><a href='https://example.org/'>y</a>"
                                         "<a href='#top'>z</a><img src='img/none.png'>")
    assert check_site.broken_index_links(tmp_path) == ["index.html -> gone/"]
    assert check_site.missing_images(tmp_path) == ["index.html -> img/none.png"]
    assert check_site.main([str(tmp_path), "--allow-roles"]) == 1


def test_code_blocks_get_highlighting_and_a_copy_button(site: Path) -> None:
    html = (site / "getting-started" / "index.html").read_text(encoding="utf-8")
    assert 'class="language-python highlight"' in html or "highlight" in html
    assert "content.code.copy" in html


def test_plugin_options_are_generated_from_the_code(site: Path) -> None:
    from vpp4dc.matching.registry import list_matchers

    html = (site / "api" / "options" / "index.html").read_text(encoding="utf-8")
    for entry in list_matchers():
        assert f"<code>{entry.name}</code>" in html, f"matcher {entry.name} has no section"
    # sgm's options with their defaults, straight from SGMMatcher.__init__
    row = re.search(r"<code>num_disparities</code></td>\s*<td><code>int</code></td>\s*<td><code>192</code>", html)
    assert row, "sgm's num_disparities (int, default 192) is missing from the options page"
    assert "<code>uniqueness_ratio</code>" in html and "<code>mode</code>" in html


def _documented_modules() -> set[str]:
    names = set()
    for page in (DOCS / "api").glob("*.md"):
        names |= set(re.findall(r"^::: ([\w.]+)", page.read_text(encoding="utf-8"), flags=re.M))
    return names


def _public_modules() -> set[str]:
    """Every public module of the core and of the two plugins (CLI-only modules excepted)."""
    roots = {"vpp4dc": ROOT / "vpp4dc", "vpp4dc_onnx": ROOT / "plugins/vpp4dc-onnx/vpp4dc_onnx",
             "vpp4dc_torch": ROOT / "plugins/vpp4dc-torch/vpp4dc_torch"}
    skip = {"vpp4dc.cli", "vpp4dc.demo", "vpp4dc.compat", "vpp4dc.__main__", "vpp4dc.testing.cli"}
    out = set()
    for name, root in roots.items():
        for path in root.rglob("*.py"):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if any(p.startswith("_") for p in parts) or (parts and parts[-1].startswith("cli")):
                continue
            out.add(".".join([name, *parts]))
    return out - skip


def test_every_public_module_has_an_api_page() -> None:
    missing = sorted(_public_modules() - _documented_modules())
    assert not missing, f"modules without an API page (add '::: NAME' to a page in docs/api/): {missing}"


def _python_blocks(page: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (DOCS / page).read_text(encoding="utf-8"), flags=re.S)


def test_the_baseline_page_example_prints_what_it_shows() -> None:
    pytest.importorskip("skimage", reason="the embedded sample needs vpp4dc[demo]")
    (block,) = [b for b in _python_blocks("choosing-the-baseline.md") if "depth_to_disparity" in b]
    shown = [line[2:] for line in block.splitlines() if line.startswith("# b = ")]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(compile(block, "choosing-the-baseline.md", "exec"), {})
    assert buf.getvalue().splitlines() == shown


def test_the_getting_started_example_runs_and_gives_the_numbers_shown() -> None:
    pytest.importorskip("skimage", reason="the embedded sample needs vpp4dc[demo]")
    pytest.importorskip("vpp4dc_onnx", reason="the shipped network needs vpp4dc-onnx")
    first, metrics = _python_blocks("getting-started.md")[:2]
    shown = re.search(r"# (MAE [\d.]+ m, RMSE [\d.]+ m)", metrics)
    assert shown is not None
    buf = io.StringIO()
    namespace: dict[str, object] = {}
    with contextlib.redirect_stdout(buf):
        exec(compile(first + metrics, "getting-started.md", "exec"), namespace)
    assert buf.getvalue().strip() == shown.group(1)
    # the home page's example is the same recipe in fewer lines: same names, same calls
    (home,) = _python_blocks("index.md")
    for call in ("motorcycle()", 'create_matcher("onnx", model="vpp-synth")', "AdaptivePattern()",
                 "VirtualRig(s.intrinsics, baseline=s.baseline)", "complete(s.image, s.sparse_depth)"):
        assert call in home and call in first


def test_the_glossary_defines_the_jargon_the_docs_use() -> None:
    headings = re.findall(r"^## (.+)$", (DOCS / "glossary.md").read_text(encoding="utf-8"), flags=re.M)
    text = " ".join(headings).lower()
    for term in ("hint", "canonical orientation", "divisor", "splatting", "hh", "design 1, 2, 3", "scpu",
                 "density", "virtual baseline", "padding", "non-hint pixels"):
        assert term in text, f"the glossary has no entry for {term!r}"


def test_the_baseline_page_gives_the_rule_the_defaults_and_the_sweep() -> None:
    text = (DOCS / "choosing-the-baseline.md").read_text(encoding="utf-8")
    assert "d = b · f / z" in text and "vpp4dc sweep baseline" in text
    for dataset, b in (("KITTI DC", "0.54"), ("DDAD", "0.30"), ("NYU Depth v2", "0.15"), ("VOID", "0.10")):
        assert re.search(rf"\| {re.escape(dataset)} \| {b} m \|", text), f"{dataset}'s default {b} m is missing"
