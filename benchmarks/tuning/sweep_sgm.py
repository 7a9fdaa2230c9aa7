"""Sweep OpenCV SGM settings and patterns for VPP on the ../shared/data frames.

    python benchmarks/tuning/sweep_sgm.py --regime 5pct [--configs round1] [--out DIR]
    python benchmarks/tuning/sweep_sgm.py --regime 500 --only default,bs5

Every setting is run on every frame (see ``common.py`` for the frames and regimes); the
per-frame rows go to ``OUT/sweep_<configs>_<regime>.csv`` and a per-dataset summary (mean MAE
/ RMSE over the dataset's frames, m, non-hint GT pixels, plus the mean over datasets of
MAE / MAE(default)) is printed. ``nearest`` and ``linear`` interpolation of the same hints are
rows too. Settings not named keep the plugin defaults of the time of the run (printed).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

C = 3  # channels of the random / adaptive colour pairs


def P(k1: int, k2: int, bs: int) -> dict[str, int]:
    return {"p1": k1 * C * bs * bs, "p2": k2 * C * bs * bs}


# Round 1: one factor at a time around the defaults of the time (bs 3, hh, uniqueness 5,
# speckle 50/2, disp12 1, pre_filter_cap 15, random 5x5 pattern).
OLD = {"block_size": 3, "mode": "hh", "uniqueness_ratio": 5, "speckle_window_size": 50,
       "speckle_range": 2, "disp12_max_diff": 1, "pre_filter_cap": 15}
ROUND1: dict[str, dict] = {
    "default": {},
    "bs1": {"block_size": 1},
    "bs5": {"block_size": 5},
    "bs7": {"block_size": 7},
    "ref17": {"block_size": 17},  # OpenCV-style P1 = 8*C*17^2, P2 = 32*C*17^2
    "ref17-cvsample": {"block_size": 17, "mode": "sgbm", "uniqueness_ratio": 10, "speckle_window_size": 100,
                       "speckle_range": 32, "disp12_max_diff": 1, "pre_filter_cap": 63},
    "P2x8": P(2, 8, 3), "P4x16": P(4, 16, 3), "P16x64": P(16, 64, 3), "P32x128": P(32, 128, 3),
    "P8x96": P(8, 96, 3), "P2x32": P(2, 32, 3), "P24x96": P(24, 96, 3),
    "sgbm": {"mode": "sgbm"}, "3way": {"mode": "3way"}, "hh4": {"mode": "hh4"},
    "u0": {"uniqueness_ratio": 0}, "u10": {"uniqueness_ratio": 10}, "u15": {"uniqueness_ratio": 15},
    "speckle-off": {"speckle_window_size": 0}, "speckle100r2": {"speckle_window_size": 100},
    "speckle200r4": {"speckle_window_size": 200, "speckle_range": 4}, "speckle50r8": {"speckle_range": 8},
    "lr-off": {"disp12_max_diff": -1}, "lr0": {"disp12_max_diff": 0}, "lr3": {"disp12_max_diff": 3},
    "pfc5": {"pre_filter_cap": 5}, "pfc31": {"pre_filter_cap": 31}, "pfc63": {"pre_filter_cap": 63},
    "rand3": {"_pattern": ["random", {"patch_size": 3}]},
    "rand7": {"_pattern": ["random", {"patch_size": 7}]},
    "adapt3": {"_pattern": ["adaptive", {"patch_size": 3}]},
    "adapt5": {"_pattern": ["adaptive", {"patch_size": 5}]},
    "adapt7": {"_pattern": ["adaptive", {"patch_size": 7}]},
}
# Round 2: combinations of the round-1 settings that helped on most datasets in both regimes.
ROUND2: dict[str, dict] = {
    "default": {},
    "bs5-u15": {"block_size": 5, "uniqueness_ratio": 15},
    "bs5-u15-sp100": {"block_size": 5, "uniqueness_ratio": 15, "speckle_window_size": 100},
    "bs5-u10-sp100": {"block_size": 5, "uniqueness_ratio": 10, "speckle_window_size": 100},
    "bs5-u15-P2x32": {"block_size": 5, "uniqueness_ratio": 15, **P(2, 32, 5)},
    "bs5-u15-sp100-P2x32": {"block_size": 5, "uniqueness_ratio": 15, "speckle_window_size": 100, **P(2, 32, 5)},
    "bs7-u15": {"block_size": 7, "uniqueness_ratio": 15},
    "bs7-u15-sp100": {"block_size": 7, "uniqueness_ratio": 15, "speckle_window_size": 100},
    "bs3-u15-P2x32": {"uniqueness_ratio": 15, **P(2, 32, 3)},
}
CONFIGS = {"round1": ROUND1, "round2": ROUND2}


def summarize(rows: list[dict], ref: str = "default") -> None:
    by = defaultdict(lambda: defaultdict(list))
    for r in rows:
        by[r["label"]][r["dataset"]].append((r["mae"], r["rmse"]))
    datasets = sorted({r["dataset"] for r in rows})
    refm = {d: np.mean([m for m, _ in by[ref][d]]) for d in datasets} if ref in by else None
    refr = {d: np.mean([s for _, s in by[ref][d]]) for d in datasets} if ref in by else None
    head = "label".ljust(16) + "".join(f"{d[:10]:>22}" for d in datasets) + "   MAE/ref  RMSE/ref"
    print(head)
    for label, per in by.items():
        cells, ratios, rr = [], [], []
        for d in datasets:
            v = per.get(d)
            if not v:
                cells.append(" " * 22)
                continue
            mae, rmse = np.mean([m for m, _ in v]), np.mean([s for _, s in v])
            cells.append(f"{mae:>10.4f} / {rmse:<9.4f}")
            if refm:
                ratios.append(mae / refm[d])
                rr.append(rmse / refr[d])
        tail = f"   {np.mean(ratios):7.3f}  {np.mean(rr):7.3f}" if ratios else ""
        print(label.ljust(16) + "".join(cells) + tail)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--regime", choices=["5pct", "500"], required=True)
    ap.add_argument("--configs", default="round1", help="a set in CONFIGS or a JSON file {label: options}")
    ap.add_argument("--only", default="", help="comma-separated labels")
    ap.add_argument("--datasets", default="kitti_dc,nyu,middlebury,ddad,motorcycle")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = ap.parse_args()
    if args.configs in CONFIGS:
        configs = CONFIGS[args.configs]
    else:
        configs = json.loads(Path(args.configs).read_text())
    if args.only:
        configs = {k: configs[k] for k in args.only.split(",")}
    miss = common.missing()
    if miss:
        print("missing data folders (their datasets are skipped): " + ", ".join(miss), file=sys.stderr)
    samples = common.load_samples(args.regime, tuple(args.datasets.split(",")))
    if not samples:
        raise SystemExit(f"no frame found under {common.DATA}")
    from vpp4dc.completion.baselines import linear_interpolation, nearest_interpolation
    from vpp4dc.matching.opencv_matchers import SGMMatcher

    print("plugin defaults now:", SGMMatcher().options, file=sys.stderr)
    rows = []
    for ds, s in samples:
        for name, fn in (("nearest", nearest_interpolation), ("linear", linear_interpolation)):
            rows.append({"regime": args.regime, "label": name, "setting": name, "dataset": ds, "frame": s.name,
                         "hints": int((s.sparse_depth > 0).sum()), **common.metrics(fn(s.sparse_depth), s),
                         "valid": 1.0, "seconds": 0.0})
    for label, cfg in configs.items():
        cfg = dict(cfg)
        pattern, popts = cfg.pop("_pattern", ["random", {}])
        opts = {"num_disparities": 192, **cfg}
        m = common.make_matcher(opts)
        setting = json.dumps({"matcher": m.options, "pattern": pattern, "pattern_options": popts}, sort_keys=True)
        for ds, s in samples:
            out, sec = common.run_vpp(s, m, pattern, popts)
            rows.append({"regime": args.regime, "label": label, "setting": setting, "dataset": ds, "frame": s.name,
                         "hints": int((s.sparse_depth > 0).sum()), **common.metrics(out.depth, s),
                         "valid": float(out.valid[s.gt_depth > 0].mean()), "seconds": sec})
        print(f"done {label}", file=sys.stderr, flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    tag = Path(args.configs).stem
    path = args.out / f"sweep_{tag}_{args.regime}.csv"
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"rows: {path}")
    summarize(rows)


if __name__ == "__main__":
    main()
