"""The mean of several checkpoints' weights (uniform, as SWA), as one file the matchers load.

    python benchmarks/average_checkpoints.py OUT.pt RUN/checkpoints/step_000750.pt RUN/checkpoints/step_001000.pt ...

The mean is ``vpp4dc_torch.averaging.average_checkpoints`` (inputs read with
``torch.load(weights_only=True)``: a run's ``step_*.pt``, a plain state dict or safetensors). ``OUT.pt`` holds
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
    from vpp4dc_torch.averaging import average_checkpoints

    from vpp4dc.errors import VPP4DCError

    try:
        mean = average_checkpoints(args.checkpoints)
    except VPP4DCError as exc:
        ap.error(str(exc))
    torch.save({"model": mean, "averaged": [p.name for p in args.checkpoints]}, args.out)
    print(f"{args.out}: the mean of {len(args.checkpoints)} checkpoints")
    return 0


if __name__ == "__main__":
    sys.exit(main())
