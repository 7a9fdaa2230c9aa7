"""Measure :func:`vpp4dc.completion.fusion.fuse` rules against nearest / linear interpolation.

    python benchmarks/tuning/fusion_eval.py --regime 5pct [--matchers JSON] [--out DIR]

For every frame (see ``common.py``) and every matcher setting, the matcher runs once; its
raw depth (NaN = no estimate) is then fused with the linear interpolation of the same hints
under every rule below, and with the pipeline's own nearest-estimate hole filling
(``vpp-fill-nearest``, the behaviour without fusion). Errors: MAE / RMSE in m on non-hint
GT pixels, mean over a dataset's frames. Rows go to ``OUT/fusion_<regime>.csv``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
from sweep_sgm import summarize  # noqa: E402

RULES: dict[str, dict] = {
    "fill-linear (r=inf)": {"radius": math.inf},
    "r=1": {"radius": 1.0},
    "r=2": {"radius": 2.0},
    "r=3": {"radius": 3.0},
    "r=5": {"radius": 5.0},
    "r=8": {"radius": 8.0},
    "r=2,falloff=4": {"radius": 2.0, "falloff": 4.0},
    "r=inf,rel<=5%": {"radius": math.inf, "max_rel_diff": 0.05},
    "r=inf,rel<=10%": {"radius": math.inf, "max_rel_diff": 0.10},
    "r=3,rel<=10%": {"radius": 3.0, "max_rel_diff": 0.10},
}
MATCHERS = {
    "sgm-default": {},
    "sgm-strict": {"uniqueness_ratio": 15, "disp12_max_diff": 0},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--regime", choices=["5pct", "500"], required=True)
    ap.add_argument("--matchers", default="", help="JSON {label: sgm options} replacing the built-in set")
    ap.add_argument("--datasets", default="kitti_dc,nyu,middlebury,ddad,motorcycle")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = ap.parse_args()
    matchers = json.loads(args.matchers) if args.matchers else MATCHERS
    miss = common.missing()
    if miss:
        print("missing data folders (their datasets are skipped): " + ", ".join(miss), file=sys.stderr)
    samples = common.load_samples(args.regime, tuple(args.datasets.split(",")))
    if not samples:
        raise SystemExit(f"no frame found under {common.DATA}")
    from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation
    from vpp4dc.completion.fusion import fuse

    rows = []

    def add(label: str, setting: str, ds: str, s, depth) -> None:
        rows.append({"regime": args.regime, "label": label, "setting": setting, "dataset": ds, "frame": s.name,
                     "hints": int((s.sparse_depth > 0).sum()), **common.metrics(depth, s)})

    for ds, s in samples:
        lin = linear_interpolation(s.sparse_depth)
        add("nearest", "nearest", ds, s, nearest_interpolation(s.sparse_depth))
        add("linear", "linear", ds, s, lin)
        for mlabel, mopts in matchers.items():
            m = common.make_matcher({"num_disparities": 192, **mopts})
            out, _ = common.run_vpp(s, m)
            raw = common.matcher_depth(out, s)
            add(f"{mlabel} fill-nearest", json.dumps(m.options), ds, s, out.depth)
            for rlabel, rule in RULES.items():
                fused = fuse(raw, s.sparse_depth, interpolated=lin, **rule)
                add(f"{mlabel} {rlabel}", json.dumps({"matcher": m.options, "fusion": rule}), ds, s, fused)
        print(f"done {ds} {s.name}", file=sys.stderr, flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"fusion_{args.regime}.csv"
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"rows: {path}")
    summarize(rows, ref="linear")


if __name__ == "__main__":
    main()
