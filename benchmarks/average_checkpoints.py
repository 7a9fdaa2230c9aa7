"""The mean of several checkpoints' weights (uniform, as SWA), as one file the matchers load.

    python benchmarks/average_checkpoints.py OUT.pt RUN/checkpoints/step_000750.pt RUN/checkpoints/step_001000.pt ...

Each input is read with ``torch.load(weights_only=True)`` (a run's ``step_*.pt``: its
``"model"``; or a plain state dict); every floating-point tensor is averaged in float64 and
stored in its own dtype, the others (counters) are taken from the first. ``OUT.pt`` holds
``{"model": state, "averaged": [names]}``: pass it as ``weights=OUT.pt`` with the run's
options (``benchmarks/eval_v2.sh``: ``V2=OUT.pt``). docs/training.md measures it against the
single checkpoints. ``OUT`` must not exist (nothing is overwritten).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    import torch

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("checkpoints", type=Path, nargs="+")
    args = ap.parse_args(argv)
    if args.out.exists():
        ap.error(f"{args.out}: exists; choose another output (nothing is overwritten)")
    states = []
    for path in args.checkpoints:
        if not path.is_file():
            ap.error(f"{path}: no such checkpoint")
        state = torch.load(path, map_location="cpu", weights_only=True)
        states.append(state["model"] if isinstance(state, dict) and "model" in state else state)
    keys = set(states[0])
    for path, state in zip(args.checkpoints, states):
        if set(state) != keys or any(state[k].shape != states[0][k].shape for k in keys):
            ap.error(f"{path}: other tensors than {args.checkpoints[0]} (not the same network)")
    mean = {k: (sum(s[k].double() for s in states) / len(states)).to(v.dtype) if v.is_floating_point() else v
            for k, v in states[0].items()}
    torch.save({"model": mean, "averaged": [p.name for p in args.checkpoints]}, args.out)
    print(f"{args.out}: the mean of {len(states)} checkpoints")
    return 0


if __name__ == "__main__":
    sys.exit(main())
