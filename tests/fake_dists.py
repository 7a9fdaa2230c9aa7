"""Fake installed plugin distributions for the registry tests (shared by several test modules)."""

from __future__ import annotations

import textwrap
from pathlib import Path


def make_dist(site: Path, dist: str, module: str, source: str, ep_name: str | None = None,
              version: str = "1.2.3") -> None:
    """Write an installed distribution (module + .dist-info with a ``vpp4dc`` entry point) into ``site``."""
    site.mkdir(parents=True, exist_ok=True)
    (site / f"{module}.py").write_text(textwrap.dedent(source))
    info = site / f"{dist.replace('-', '_')}-{version}.dist-info"  # wheel naming: no dash in the name
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(f"[vpp4dc]\n{ep_name or module} = {module}\n")
