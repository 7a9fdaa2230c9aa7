"""The ``test-matcher`` sub-command: run the conformance kit on a registered matcher.

``vpp4dc test-matcher NAME [--matcher-options JSON] [--expected-failure CHECK=REASON ...] [--size H W]``
prints a table (check, status, time, message) and exits 1 if any check fails, else 0.
``--options`` is a deprecated alias of ``--matcher-options`` (the flag ``complete``, ``eval``
and ``sweep`` take): it still works, with a ``FutureWarning``.
`add_command` is self-contained: it sets ``func`` on the sub-parser, and ``func(args)``
returns the exit code.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from typing import Any


def _parse_expected(items: list[str]) -> dict[str, str]:
    from vpp4dc.testing import CHECKS

    out: dict[str, str] = {}
    for item in items:
        check, sep, reason = item.partition("=")
        check = check.strip()
        if not sep or not check:
            raise SystemExit(f"--expected-failure: expected CHECK=REASON, got {item!r}")
        if check not in CHECKS:
            raise SystemExit(f"--expected-failure: unknown check {check!r}; known: {', '.join(CHECKS)}")
        out[check] = reason.strip() or "expected failure"
    return out


def matcher_options_text(args: argparse.Namespace) -> tuple[str, str | None]:
    """``(flag, JSON text)`` of the matcher options: ``--matcher-options``, or the deprecated
    ``--options`` (with a ``FutureWarning``); both at once is a ``SystemExit`` naming them."""
    new, old = getattr(args, "matcher_options", None), getattr(args, "options", None)
    if old is None:
        return "--matcher-options", new
    if new is not None:
        raise SystemExit("test-matcher: give --matcher-options only (--options is its deprecated alias), not both")
    warnings.warn("test-matcher --options is deprecated: use --matcher-options, as complete, eval and sweep do",
                  FutureWarning, stacklevel=2)
    return "--options", old


def run(args: argparse.Namespace, *, stdout: Any = None) -> int:
    """Run the kit as ``args`` says, print the table to ``stdout``; return the exit code."""
    from vpp4dc.testing import check_matcher, format_results

    stdout = stdout if stdout is not None else sys.stdout
    flag, text = matcher_options_text(args)
    try:
        options = json.loads(text) if text else {}
    except json.JSONDecodeError as exc:
        raise SystemExit(f"{flag}: not valid JSON ({exc})") from exc
    if not isinstance(options, dict):
        raise SystemExit(f"{flag}: must be a JSON object, got {text!r}")
    expected = _parse_expected(args.expected_failure or [])
    results = check_matcher(
        args.name, options=options, expected_failures=expected, on_fail="return", size=tuple(args.size)
    )
    print(format_results(results), file=stdout)
    failed = [r.check for r in results if r.status == "fail"]
    total = sum(r.seconds for r in results)
    if failed:
        print(f"\nmatcher {args.name!r}: {len(failed)} check(s) failed: {', '.join(failed)} ({total:.2f}s)", file=stdout)
        return 1
    print(f"\nmatcher {args.name!r}: all checks passed or were expected to fail ({total:.2f}s)", file=stdout)
    return 0


def add_command(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``test-matcher`` to an ``argparse`` sub-parsers object; returns the new parser."""
    p = subparsers.add_parser(
        "test-matcher",
        help="run the matcher conformance kit (vpp4dc.testing) on a registered matcher",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("name", help="registered matcher name, e.g. sgm")
    p.add_argument("--matcher-options", default=None, metavar="JSON",
                   help='matcher options as a JSON object, e.g. \'{"num_disparities": 32}\'')
    p.add_argument("--options", default=None, metavar="JSON", help="deprecated alias of --matcher-options")
    p.add_argument("--expected-failure", action="append", default=[], metavar="CHECK=REASON",
                   help="treat a failure of CHECK as expected (xfail); repeatable")
    p.add_argument("--size", nargs=2, type=int, default=[64, 96], metavar=("H", "W"), help="test image size (default 64 96)")
    p.set_defaults(func=run)
    return p
