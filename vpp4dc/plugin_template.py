"""``vpp4dc new-plugin NAME [-o DIR]``: write a working minimal matcher plugin distribution.

The plugin template ships with the core (no ``contrib/`` checkout needed): the command, or
[`write_plugin`][vpp4dc.plugin_template.write_plugin] from Python, writes ``DIR/vpp4dc-NAME/``::

    vpp4dc-NAME/
        pyproject.toml              # distribution vpp4dc-NAME, entry point NAME = "vpp4dc_NAME" in group vpp4dc
        README.md                   # the next steps
        vpp4dc_NAME/__init__.py     # NameMatcher (a numpy SAD block matcher) + the register_matchers hook
        tests/test_conformance.py   # vpp4dc.testing.parametrize_with_checks on the matcher, and the hook

(``NAME`` with ``-`` written ``_`` in the package name). The matcher is deliberately simple
but real: it passes every check of the conformance kit as written, so the author starts from a
green test suite and replaces ``compute`` with their own algorithm. ``pip install -e
vpp4dc-NAME`` then makes ``vpp4dc plugins`` list ``NAME`` and ``vpp4dc test-matcher NAME``
run the kit.
"""

from __future__ import annotations

import argparse
import re
import shutil
import string
import sys
from pathlib import Path
from typing import Any

from vpp4dc.errors import InputError, OutputError

__all__ = ["NAME_PATTERN", "add_command", "plugin_files", "write_plugin"]

#: a plugin name: lower-case letters and digits, words joined by ``-`` or ``_`` (``mine``, ``my-sad``)
NAME_PATTERN = re.compile(r"[a-z][a-z0-9]*(?:[-_][a-z0-9]+)*")

PYPROJECT = """\
[build-system]
requires = ["setuptools>=64", "wheel"]
build-backend = "setuptools.build_meta"

[project]
name = "$dist"
version = "0.1.0"
description = "The $name stereo matcher for vpp4dc"
readme = "README.md"
requires-python = ">=3.10"
dependencies = ["vpp4dc>=0.1", "numpy>=1.24"]

[project.optional-dependencies]
testing = ["vpp4dc[testing]", "pytest>=7.4"]

# vpp4dc loads every module listed in this entry-point group and calls its hooks
[project.entry-points.vpp4dc]
$name = "$package"

[tool.setuptools]
packages = ["$package"]
"""

README = """\
# $dist

A stereo matcher plugin for [vpp4dc](https://pypi.org/project/vpp4dc/), registered as `$name`
(written by `vpp4dc new-plugin $name`).

1. `pip install -e .` (in this folder): `vpp4dc plugins` lists `$name`.
2. `pytest tests` runs the conformance kit (`vpp4dc.testing.parametrize_with_checks`), one
   test per check (ids `$name-odd_sizes`, ...); `vpp4dc test-matcher $name` runs it from the
   command line, `--matcher-options '{"max_disparity": 32}'` with options.
3. Replace `$cls.compute` in `$package/__init__.py` with your algorithm; keep `info`
   honest (the module docstring states the contract). A check you cannot pass yet goes into
   `EXPECTED_FAILED_CHECKS` in `tests/test_conformance.py` with the reason: it then reports
   `xfailed`, not `failed`.
4. `vpp4dc complete --matcher $name ...` and `vpp4dc eval DATASET --method vpp:$name` use it.
5. In CI set `VPP4DC_STRICT_PLUGINS=1`, so an import error in the plugin fails loudly.
"""

MODULE = '''\
"""The $name stereo matcher for vpp4dc: sum of absolute differences over a box, winner-takes-all.

The contract (vpp4dc's docs/plugins.md):

* ``compute(left, right, *, context=None, hints=None)`` receives two float32 ``(H, W, C)``
  images (``C`` 1 or 3) in 0..255; ``left`` is the reference view and the target camera is to
  the right: a point at column ``x`` in ``left`` is at ``x - d`` in ``right``. Never modify
  the inputs.
* It returns a float32 ``(H, W)`` disparity in pixels referenced to ``left``, ``>= 0``, NaN
  where there is no estimate, never inf, never above ``info.max_disparity``.
* ``info`` tells the truth: ``divisor`` (the pipeline pads height and width to multiples of it),
  ``uses_context`` / ``uses_hints`` False mean ``context`` / ``hints`` are ignored, and
  ``info.name`` is the registered name.
* The matcher is deterministic and picklable, and ``create_matcher("$name", **options)``
  rebuilds an equivalent one.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

import vpp4dc
from vpp4dc.matching.matcher import MatcherInfo

__all__ = ["$cls", "register_matchers"]
__version__ = "0.1.0"


def grey(image: NDArray) -> NDArray[np.float64]:
    """The mean of the channels of an ``(H, W, C)`` image (a copy: the input is not touched)."""
    arr = np.asarray(image, dtype=np.float64)
    return arr.mean(axis=2) if arr.ndim == 3 else arr.copy()


def box_mean(values: NDArray[np.float64], radius: int) -> NDArray[np.float64]:
    """The mean of ``values`` ``(H, W)`` over a ``(2 radius + 1)`` square window, edges clipped."""
    h, w = values.shape
    c = np.zeros((h + 1, w + 1))
    c[1:, 1:] = values.cumsum(axis=0).cumsum(axis=1)
    y0, y1 = np.clip(np.arange(h) - radius, 0, h), np.clip(np.arange(h) + radius + 1, 0, h)
    x0, x1 = np.clip(np.arange(w) - radius, 0, w), np.clip(np.arange(w) + radius + 1, 0, w)
    total = c[y1][:, x1] - c[y0][:, x1] - c[y1][:, x0] + c[y0][:, x0]
    return total / ((y1 - y0)[:, None] * (x1 - x0)[None, :])


class $cls:
    """SAD block matching, winner-takes-all with a parabola sub-pixel fit (numpy, CPU)."""

    def __init__(self, *, max_disparity: int = 64, radius: int = 2) -> None:
        if isinstance(max_disparity, bool) or int(max_disparity) != max_disparity or max_disparity < 1:
            raise ValueError(f"max_disparity: must be an integer >= 1, got {max_disparity!r}")
        if isinstance(radius, bool) or int(radius) != radius or radius < 0:
            raise ValueError(f"radius: must be an integer >= 0, got {radius!r}")
        self.max_disparity, self.radius = int(max_disparity), int(radius)
        self.info = MatcherInfo(name="$name", description=f"SAD {2 * self.radius + 1}x{2 * self.radius + 1} WTA",
                                max_disparity=float(self.max_disparity), divisor=1, uses_context=False)

    def __repr__(self) -> str:
        return f"$cls(max_disparity={self.max_disparity}, radius={self.radius})"

    def compute(
        self, left: NDArray[np.float32], right: NDArray[np.float32], *, context: NDArray | None = None,
        hints: NDArray | None = None,
    ) -> NDArray[np.float32]:
        """Left-referenced float32 ``(H, W)`` disparity in px, NaN where ``x - d < 0`` for every ``d``."""
        gl, gr = grey(left), grey(right)
        h, w = gl.shape
        dmax = min(self.max_disparity, w - 1)
        cost = np.full((dmax + 1, h, w), np.inf)
        for d in range(dmax + 1):
            diff = np.zeros((h, w))
            diff[:, d:] = np.abs(gl[:, d:] - gr[:, : w - d])
            cost[d, :, d:] = box_mean(diff, self.radius)[:, d:]
        best = np.argmin(cost, axis=0)
        rows, cols = np.indices((h, w))
        c0 = cost[best, rows, cols]
        cm = cost[np.maximum(best - 1, 0), rows, cols]
        cp = cost[np.minimum(best + 1, dmax), rows, cols]
        inner = (best > 0) & (best < dmax) & np.isfinite(cm) & np.isfinite(cp)
        denom = np.where(inner, cm - 2 * c0 + cp, 1.0)
        shift = np.where(inner & (denom > 0), 0.5 * (cm - cp) / np.where(denom > 0, denom, 1.0), 0.0)
        disparity = np.clip(best + np.clip(shift, -0.5, 0.5), 0, dmax).astype(np.float32)
        disparity[~np.isfinite(c0)] = np.nan
        return disparity


@vpp4dc.hookimpl
def register_matchers(register):
    """Register the matcher under the name users pass to ``create_matcher`` / ``--matcher``."""
    register("$name", $cls)
'''

TEST = '''\
"""The conformance kit on $name: one test per check (ids $name-odd_sizes, ...), and the hook."""

from vpp4dc.testing import parametrize_with_checks

import $package
from $package import $cls

# checks that fail for a known reason, e.g. {"odd_sizes": "needs sizes divisible by 8"}:
# they then report xfailed with the reason instead of failed
EXPECTED_FAILED_CHECKS: dict[str, str] = {}


@parametrize_with_checks([$cls()], expected_failed_checks={"$name": EXPECTED_FAILED_CHECKS})
def test_conformance(matcher, check):
    check(matcher)


def test_the_hook_registers_the_matcher():
    registered = {}
    $package.register_matchers(register=lambda name, factory, **kw: registered.setdefault(name, factory))
    assert set(registered) == {"$name"}
    assert registered["$name"](max_disparity=16).info.name == "$name"
'''


def _names(name: str) -> dict[str, str]:
    if not isinstance(name, str) or NAME_PATTERN.fullmatch(name) is None:
        raise InputError(f"plugin name {name!r}: not a valid name: use lower-case letters and digits, words "
                         "joined by '-' or '_', starting with a letter (e.g. mine, my-sad)")
    words = re.split(r"[-_]", name)
    return {"name": name, "dist": f"vpp4dc-{name}", "package": "vpp4dc_" + "_".join(words),
            "cls": "".join(w.capitalize() for w in words) + "Matcher"}


def plugin_files(name: str) -> dict[str, str]:
    """``{relative path: text}`` of the plugin distribution for matcher ``name`` (an
    [`InputError`][vpp4dc.errors.InputError] when ``name`` does not match `NAME_PATTERN`)."""
    n = _names(name)
    sub = {k: string.Template(v).substitute(n) for k, v in
           (("pyproject", PYPROJECT), ("readme", README), ("module", MODULE), ("test", TEST))}
    return {"pyproject.toml": sub["pyproject"], "README.md": sub["readme"],
            f"{n['package']}/__init__.py": sub["module"], "tests/test_conformance.py": sub["test"]}


def write_plugin(name: str, out: str | Path = ".") -> Path:
    """Write the plugin distribution for matcher ``name`` to ``out/vpp4dc-NAME``; returns that folder.

    Raises:
        InputError: ``name`` is not a plugin name (see `NAME_PATTERN`).
        OutputError: ``out/vpp4dc-NAME`` exists already (nothing is overwritten), or ``out``
            cannot be written.
    """
    files = plugin_files(name)
    root = Path(out) / _names(name)["dist"]
    if root.exists() or root.is_symlink():
        raise OutputError(f"{root} exists already (nothing is overwritten): remove it or choose another -o")
    try:
        for rel, text in files.items():
            path = root / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
    except OSError as exc:
        shutil.rmtree(root, ignore_errors=True)  # no half-written plugin that a rerun would refuse
        raise OutputError(f"cannot write the plugin to {root} ({exc.strerror or exc})") from None
    return root


def run(args: argparse.Namespace) -> int:
    """``vpp4dc new-plugin``: write the plugin, print what was written and what to do next."""
    root = write_plugin(args.name, args.output)
    for rel in plugin_files(args.name):
        print(root / rel)
    from vpp4dc.matching.registry import matcher_origin

    origin = matcher_origin(args.name)
    if origin is not None:
        print(f"vpp4dc new-plugin: note: a matcher named {args.name!r} is installed already (distribution "
              f"{origin!r}); installing this plugin too makes the name conflict: rename it", file=sys.stderr)
    print(f"\nnext: pip install -e {root}  (then `vpp4dc plugins` lists {args.name!r}), "
          f"pytest {root / 'tests'}, and replace compute with your matcher")
    return 0


def add_command(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``new-plugin`` to an ``argparse`` sub-parsers object; returns the new parser."""
    p = subparsers.add_parser("new-plugin", help="write a working minimal matcher plugin distribution to start from",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("name", help="the matcher's registered name, e.g. mine (distribution vpp4dc-NAME)")
    p.add_argument("-o", "--output", default=".", help="folder to write vpp4dc-NAME/ into (default: the current one)")
    p.set_defaults(func=run)
    return p
