"""The ``vpp4dc weights`` sub-command: the weights that ship with vpp4dc-torch (no torch import).

    vpp4dc weights            # JSON list: name, matcher, file, sha256, options, card
    vpp4dc weights --check    # also hash every file; exit 1 if one is missing or damaged
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def add_weights_command(subparsers: Any) -> None:
    p = subparsers.add_parser("weights", help="list the weights shipped with vpp4dc-torch (weights=NAME)",
                              description="List the weights that ship inside vpp4dc-torch and load offline by "
                                          "name, e.g. create_matcher('raft-stereo', weights='vpp-synth').")
    p.add_argument("--check", action="store_true", help="hash every file against its recorded sha256")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vpp4dc.errors import PluginError

    from .pretrained import check_file, list_weights

    rows, bad = [], 0
    for w in list_weights():
        row: dict[str, Any] = {"name": w.name, "matcher": w.matcher, "file": str(w.path), "sha256": w.sha256,
                               "options": dict(w.options), "card": str(w.card), "summary": w.summary}
        if args.check:
            try:
                check_file(w)
                row["ok"] = True
            except PluginError as exc:
                row["ok"], row["error"] = False, str(exc)
                bad += 1
        rows.append(row)
    json.dump(rows, sys.stdout, indent=2)
    sys.stdout.write("\n")
    if bad:
        print(f"vpp4dc weights: {bad} file(s) missing or damaged; reinstall vpp4dc-torch", file=sys.stderr)
        return 1
    return 0
