"""``vpp4dc export``: the torch matchers as ONNX models (added to the CLI through the plugin hook).

Building the parser imports neither torch nor the networks; running the command does.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from vpp4dc.errors import InputError


def cmd_export(args: argparse.Namespace) -> int:
    from .export import export_onnx

    options: dict[str, Any] = {}
    if args.matcher_options:
        try:
            options = json.loads(args.matcher_options)
        except json.JSONDecodeError as exc:
            raise InputError(f"--matcher-options: not valid JSON ({exc.msg}): {args.matcher_options!r}") from None
        if not isinstance(options, dict):
            raise InputError(f"--matcher-options: expected a JSON object, got {args.matcher_options!r}")
    if args.config:
        options["config"] = args.config
    if args.context_variant:
        options["context_variant"] = True
    result = export_onnx(args.matcher, weights=args.weights, height=args.height, width=args.width,
                         output=args.output, dynamic=args.dynamic, iters=args.iters, options=options,
                         overwrite=args.overwrite, verify=not args.no_verify)
    d = result.description
    size = f"dynamic (multiples of {d.divisor})" if d.dynamic else f"{d.height}x{d.width}"
    print(f"wrote {result.model} ({result.model.stat().st_size / 2**20:.1f} MiB, {d.name}, size {size}, "
          f"{result.seconds:.1f} s) and its description {result.description_file}")
    inputs = ", ".join(d.input_names) + (f" (hints filled by {d.hints_init} interpolation)" if d.hints_init else "")
    print(f"inputs: {inputs}")
    v = result.verification
    if v is None:
        print(f"not verified (--no-verify): check it with vpp4dc test-matcher onnx --matcher-options "
              f"'{{\"model\": \"{result.model}\"}}'")
    else:
        others = ", ".join(f"{name} {status} ({message})" for name, status, message in v.checks if status != "pass")
        print(f"verified: conformance kit {v.passed}/{len(v.checks)} checks passed{'; ' + others if others else ''}; "
              f"ONNX Runtime vs torch on {' and '.join(f'{h}x{w}' for h, w in v.frames)} frames: "
              f"max difference {v.max_diff_px:.2g} px")
        for note in v.notes:
            print(f"note: {note}")
    print(f"run it with: vpp4dc complete --matcher onnx --model {result.model} ...")
    return 0


def add_command(subparsers: Any) -> None:
    """Add ``export`` to the ``vpp4dc`` sub-commands."""
    p = subparsers.add_parser(
        "export", help="export a torch matcher to ONNX (with its model description)",
        description="Export RAFT-Stereo (default / realtime / RGB-context variant / shipped vpp-synth) or "
                    "IGEV-Stereo to an ONNX model that `--matcher onnx --model FILE` runs without torch. Every "
                    "input the network reads (RGB context, hints) is a graph input; options the graph cannot "
                    "represent are refused. The model is verified after writing (see --no-verify).")
    p.add_argument("matcher", help="raft-stereo or igev-stereo")
    p.add_argument("--weights", required=True,
                   help="local checkpoint of the matcher, or a shipped weights name (vpp-synth: its card's options "
                        "are filled in)")
    p.add_argument("--height", type=int, required=True, help="traced input height, a multiple of 32")
    p.add_argument("--width", type=int, required=True, help="traced input width, a multiple of 32")
    p.add_argument("--dynamic", action="store_true", help="accept any height/width (multiples of 32) at run time")
    p.add_argument("--iters", type=int, default=None, help="GRU iterations unrolled into the graph")
    p.add_argument("--config", default=None, help="raft-stereo: default or realtime")
    p.add_argument("--context-variant", action="store_true", help="raft-stereo: the RGB-context (vppdc) variant")
    p.add_argument("--matcher-options", default=None, help="JSON object of further matcher options")
    p.add_argument("-o", "--output", required=True, help="the .onnx file to write (description: same name, .json)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing model and description")
    p.add_argument("--no-verify", action="store_true",
                   help="skip the check after writing (conformance kit + ONNX Runtime vs torch on a small frame); "
                        "without it a model that fails is removed and the command exits 1")
    p.set_defaults(func=cmd_export)
