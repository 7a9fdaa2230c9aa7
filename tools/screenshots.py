"""Screenshots of the documentation site and of an evaluation report, in headless Chromium.

    python tools/screenshots.py SITE_DIR OUT_DIR [--report EVAL_DIR] [--chromium PATH]

``SITE_DIR`` is a built site (``make docs`` writes ``build/site``); ``EVAL_DIR`` an output
folder of ``vpp4dc eval`` (its ``report.html``). Writes ``OUT_DIR/<name>.png`` for the home
page, getting started, the method page, one API page and the report, and prints each path.
``make screenshots`` runs it on the site and on an evaluation of the ``../shared`` KITTI DC
frames (or, without ``../shared``, of the embedded sample).

Chromium comes from the system packages (Debian: ``apt-get install chromium``); it is started
with the flags a closed network needs (no background networking, no component updates) and a
fresh, temporary profile. Nothing here is part of the package or of the test suite.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

PAGES = {
    "site_home": "index.html",
    "site_getting_started": "getting-started/index.html",
    "site_method": "method/index.html",
    "site_api_completion": "api/completion/index.html",
}
FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--hide-scrollbars",
]


def find_chromium(given: str | None) -> str:
    """The Chromium executable: ``given``, else the first of chromium / chromium-browser on PATH."""
    for name in ([given] if given else ["chromium", "chromium-browser", "google-chrome"]):
        path = shutil.which(name) if name else None
        if path:
            return path
    sys.exit("no Chromium found: install the system package (Debian: apt-get install chromium) or pass --chromium")


def shoot(chromium: str, page: Path, out: Path, size: tuple[int, int]) -> None:
    """Render ``page`` (a local HTML file) at ``size`` (width, height px) into the PNG ``out``."""
    if not page.is_file():
        sys.exit(f"missing page {page}: build the site first (make docs)")
    with tempfile.TemporaryDirectory() as profile:
        cmd = [chromium, *FLAGS, f"--user-data-dir={profile}", f"--window-size={size[0]},{size[1]}",
               f"--screenshot={out}", page.resolve().as_uri()]
        subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    if not out.is_file() or out.stat().st_size == 0:
        sys.exit(f"Chromium wrote no screenshot for {page}")
    print(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("site", type=Path, help="built site folder (make docs: build/site)")
    ap.add_argument("out", type=Path, help="folder for the PNGs (created)")
    ap.add_argument("--report", type=Path, help="a `vpp4dc eval` output folder with report.html")
    ap.add_argument("--chromium", help="Chromium executable (default: from PATH)")
    args = ap.parse_args(argv)
    chromium = find_chromium(args.chromium)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, rel in PAGES.items():
        shoot(chromium, args.site / rel, args.out / f"{name}.png", (1280, 1600))
    if args.report is not None:
        shoot(chromium, args.report / "report.html", args.out / "eval_report.png", (1280, 2200))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
