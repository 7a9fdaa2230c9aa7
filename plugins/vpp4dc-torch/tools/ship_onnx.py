"""Ship a shipped torch network as an ONNX model inside vpp4dc-onnx (one command, from a checkout)::

    python plugins/vpp4dc-torch/tools/ship_onnx.py [--name vpp-synth] [--check]

Exports the shipped safetensors exactly as ``vpp4dc export`` does with the arguments recorded in
the registry (``vpp4dc_onnx.shipped``: ``raft-stereo --weights vpp-synth --dynamic --height 64
--width 96``; the export verifies itself: conformance kit + ONNX Runtime vs torch), then writes,
inside ``plugins/vpp4dc-onnx/vpp4dc_onnx/models/``:

- ``raft-stereo-small-vpp-synth.onnx``: the float32 graph, its model description in the
  metadata (inputs left, right, context, hints; hints filled by nearest interpolation);
- ``raft-stereo-small-vpp-synth.md``: the weights card of vpp4dc-torch (the same text, byte for
  byte) followed by a section on the ONNX file (its sha256, size, the command);

and puts the file's sha256 and the weights' sha256 into ``vpp4dc_onnx/shipped.py``. With
``--check`` nothing is written: it exits 1 if the shipped file's outputs differ from a fresh
export's by more than 1e-4 px on a frame (or, when the export is byte-identical, says so).
Needs torch, onnx and onnxruntime (vpp4dc-torch[export] + vpp4dc-onnx).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]


def export_fresh(folder: Path, name: str) -> Path:
    """Export the shipped safetensors of tag ``name`` with the registry's arguments into ``folder``;
    the .onnx path."""
    from vpp4dc_onnx.shipped import get_model

    from vpp4dc.cli import main as cli

    entry = get_model(name)
    assert entry is not None
    out = folder / entry.file
    rc = cli(["export", *entry.export, "-o", str(out)])
    if rc != 0:
        raise SystemExit(f"ship_onnx: vpp4dc export {' '.join(entry.export)} failed (exit {rc})")
    return out


def card_text(torch_card: str, name: str, file: str, digest: str, size: int, weights_sha256: str,
              export: tuple[str, ...], init: str = "nearest") -> str:
    """The ONNX card: the torch weights card verbatim, then the ONNX file's section."""
    return torch_card.rstrip("\n") + "\n\n" + "\n".join([
        "## ONNX model (vpp4dc-onnx)",
        "",
        "```python",
        "from vpp4dc.matching.registry import create_matcher",
        f'matcher = create_matcher("onnx", model="{name}")   # no torch: onnxruntime only',
        "```",
        "",
        "| | |",
        "|---|---|",
        f"| file | `vpp4dc_onnx/models/{file}` ({size / 1e6:.2f} MB, float32, opset 17) |",
        f"| sha256 | `{digest}` (checked on every load) |",
        f"| exported from | the safetensors above (sha256 `{weights_sha256}`) |",
        f"| command | `vpp4dc export {' '.join(export)} -o FILE` (via `python plugins/vpp4dc-torch/tools/ship_onnx.py`) |",
        "| inputs | `left`, `right`, `context` (N, 3, H, W) RGB 0..255; `hints` (N, 1, H, W) px, the "
        f"{init} interpolation of the hints (done by the `onnx` matcher); H, W multiples of 32 (dynamic) |",
        "| agreement | ONNX Runtime vs torch: <= 1e-3 px max disparity difference (checked on every export "
        "and in CI on a KITTI frame) |",
        "",
    ])


def max_output_difference(a: Path, b: Path) -> float:
    """Max |a - b| px of two exports of the network on one seeded 64x96 frame (hints, context)."""
    import numpy as np

    from vpp4dc.matching.registry import create_matcher
    from vpp4dc_torch.export import max_disparity_difference

    g = np.random.default_rng(3)
    left = g.uniform(0, 255, (64, 96, 3)).astype(np.float32)
    hints = np.where(g.random((64, 96)) < 0.05, 6.0, np.nan).astype(np.float32)
    kw = dict(context=g.uniform(0, 255, (64, 96, 3)).astype(np.float32), hints=hints)
    outs = [create_matcher("onnx", model=str(p), providers="cpu").compute(left, np.roll(left, -6, axis=1), **kw)
            for p in (a, b)]
    return max_disparity_difference(outs[0], outs[1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="compare the shipped file with a fresh export; write nothing")
    ap.add_argument("--name", default="vpp-synth", help="the tag (torch weights and ONNX model of that name)")
    args = ap.parse_args(argv)

    from vpp4dc_onnx import shipped
    from vpp4dc_torch import pretrained

    from vpp4dc.io import file_sha256, write_bytes, write_text

    entry = shipped.get_model(args.name)
    weights = pretrained.get_weights("raft-stereo", args.name)
    if entry is None or weights is None:
        raise SystemExit(f"{args.name!r}: add the entry to vpp4dc_onnx/shipped.py and vpp4dc_torch/pretrained.py first")
    with tempfile.TemporaryDirectory(prefix="ship-onnx-") as folder:
        fresh = export_fresh(Path(folder), args.name)
        if args.check:
            if fresh.read_bytes() == entry.path.read_bytes():
                print(f"{entry.path.name}: byte-identical to a fresh export")
                return 0
            diff = max_output_difference(fresh, entry.path)
            print(f"{entry.path.name}: not byte-identical; max output difference {diff:.3g} px")
            return 0 if diff <= 1e-4 else 1
        shipped.MODELS_DIR.mkdir(exist_ok=True)
        write_bytes(entry.path, fresh.read_bytes())
    digest = file_sha256(entry.path)
    write_text(entry.card, card_text(weights.card.read_text(encoding="utf-8"), entry.name, entry.file, digest, entry.path.stat().st_size,
                                     weights.sha256, entry.export, str(weights.options.get("init", "nearest"))))
    reg = Path(shipped.__file__)
    text = reg.read_text(encoding="utf-8")
    text, n = re.subn(rf'(file="{re.escape(entry.file)}",\n\s+sha256=)"[0-9a-f]*",\n(\s+weights_sha256=)"[0-9a-f]*",',
                      rf'\1"{digest}",\n\2"{weights.sha256}",', text)
    if n != 1:
        raise SystemExit(f"shipped.py: the {entry.name} entry (file={entry.file!r}) was not found")
    write_text(reg, text)
    print(f"wrote {entry.path} ({entry.path.stat().st_size / 1e6:.2f} MB, sha256 {digest}) and {entry.card}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
