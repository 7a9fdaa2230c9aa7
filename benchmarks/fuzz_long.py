"""The long fuzz profile of ``tests/test_fuzz.py`` (see docs/robustness.md).

Run from the repository root::

    python benchmarks/fuzz_long.py                  # 1500 random examples per fuzz test
    python benchmarks/fuzz_long.py --examples 5000  # more
    python benchmarks/fuzz_long.py -k readers       # only the matching fuzz tests

It runs pytest on ``tests/test_fuzz.py`` with ``VPP4DC_FUZZ=long`` (the
``vpp4dc-fuzz-long`` hypothesis profile, not derandomized: every run tries new inputs),
prints hypothesis' statistics, then one line per test and the total number of examples
run. The exit status is pytest's (0 when no input broke the property). A failure prints the
falsifying example and a ``@reproduce_failure`` blob to paste into the test.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=None, help="examples per fuzz test (default: the profile's 1500)")
    parser.add_argument("-k", default=None, help="pytest -k expression selecting fuzz tests")
    args = parser.parse_args(argv)
    env = {**os.environ, "VPP4DC_FUZZ": "long"}
    if args.examples is not None:
        env["VPP4DC_FUZZ_EXAMPLES"] = str(args.examples)
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--hypothesis-show-statistics",
           str(ROOT / "tests" / "test_fuzz.py")]
    if args.k:
        cmd += ["-k", args.k]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    out = proc.stdout + proc.stderr
    print(proc.stdout, end="")
    total = 0
    # hypothesis' statistics: "tests/test_fuzz.py::test_x:" then "- N passing, M failing, and K invalid ..."
    for name, block in re.findall(r"^(tests/test_fuzz\.py::\w+):\n(.*?)(?=^\S|\Z)", out, re.M | re.S):
        counts = [tuple(map(int, m)) for m in re.findall(r"(\d+) passing(?: examples?)?, (\d+) failing(?: examples?)?,? (?:and )?(\d+) invalid", block)]
        passing = sum(c[0] for c in counts)
        failing = sum(c[1] for c in counts)
        invalid = sum(c[2] for c in counts)
        total += passing + failing
        print(f"{name}: {passing} passing, {failing} failing, {invalid} invalid examples")
    print(f"fuzz examples run: {total} (exit status {proc.returncode})")
    return proc.returncode


if __name__ == "__main__":
    raise SystemExit(main())
