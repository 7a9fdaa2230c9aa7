"""Test-time ensembles (``--ensemble N``) against a single run, on the ``../shared`` datasets.

    python benchmarks/ensemble_shared.py OUT [--method sgm|network] [--datasets kitti_dc,nyu_v2]
        [--hints 0.05,500] [--sizes 1,2,4,8] [--variants seeds|varied] [--limit K]

For each dataset and hint setting, one ``vpp4dc eval`` run evaluates the N = 1, 2, 4, 8
variants of one method side by side (same frames, same hints: sampled from the ground truth,
seed 0; DDAD-like: that share / count of its LiDAR), so each row's accuracy and time are
measured in the same process as the single run. ``--method sgm``: VPP + SGM with the random
5x5 pattern; ``network``: the shipped network through ONNX Runtime with the adaptive pattern
(the default method). ``--variants seeds`` (default) changes only the pattern seed of each
member; ``varied`` also cycles the patch size (5, 3, 7) and the baseline (1.0, 0.8, 1.25 x the
dataset's), member 0 being the single run. Prints a Markdown table (MAE / RMSE in metres on non-hint pixels, the
mean over frames; seconds per frame as ``eval`` measured them) and keeps every run under OUT
(a rerun resumes). Stops if ``../shared/data`` (or ``$VPP4DC_DATA``) is missing.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_projector import DATA_DIR  # noqa: E402

METHODS = {
    "sgm": {"matcher": "sgm", "pattern": "random"},
    "network": {"matcher": "onnx", "options": {"model": "vpp-synth"}, "pattern": "adaptive"},
}


def data_root() -> Path:
    """The shared datasets' folder (``bench_projector.DATA_DIR``: ``$VPP4DC_DATA`` or
    ``../shared/data`` beside the checkout); stops when it is missing."""
    if not DATA_DIR.is_dir():
        sys.exit(f"no shared datasets at {DATA_DIR}: set VPP4DC_DATA (this benchmark has no synthetic fallback)")
    return DATA_DIR


def hint_flag(value: str) -> list[str]:
    """``0.05`` -> ``--density 0.05``; ``500`` -> ``--hints 500``."""
    return ["--density", value] if "." in value else ["--hints", value]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--method", choices=sorted(METHODS), default="network")
    ap.add_argument("--datasets", default="kitti_dc,nyu_v2,middlebury,ddad_like")
    ap.add_argument("--hints", default="0.05,500")
    ap.add_argument("--sizes", default="1,2,4,8")
    ap.add_argument("--variants", choices=["seeds", "varied"], default="seeds")
    ap.add_argument("--limit", type=int, default=None, help="first K frames of each dataset")
    args = ap.parse_args(argv)
    root = data_root()
    sizes = [int(s) for s in args.sizes.split(",")]
    vpp4dc = Path(sys.executable).with_name("vpp4dc")
    rows = []
    for ds in args.datasets.split(","):
        for hints in args.hints.split(","):
            out = args.out / f"{args.method}-{args.variants}" / ds / hints
            cmd = [str(vpp4dc), "eval", str(root / ds), *hint_flag(hints), "--no-images", "--no-report", "-q", "-o", str(out)]
            if args.limit:
                cmd += ["--limit", str(args.limit)]
            for n in sizes:
                ens: int | dict[str, object] = n
                if args.variants == "varied":
                    ens = {"size": n, "patch_sizes": [5, 3, 7], "baselines": [1.0, 0.8, 1.25]}
                cmd += ["--method", json.dumps({**METHODS[args.method], "ensemble": ens, "label": f"{args.method}-ens{n}"})]
            print("+", " ".join(cmd), file=sys.stderr, flush=True)
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            with open(out / "metrics.csv", newline="") as f:
                by_label = {r["method"]: r for r in csv.DictReader(f)}
            for n in sizes:
                r = by_label[f"{args.method}-ens{n}"]
                rows.append((ds, "5 %" if hints == "0.05" else (f"{float(hints):.0%}" if "." in hints else hints), n,
                             float(r["non_hint_mae"]), float(r["non_hint_rmse"]), float(r["seconds"]), int(r["frames"])))
    print(f"| dataset | hints | N | MAE (m) | RMSE (m) | s / frame | frames |  ({args.method}, {args.variants})")
    print("|---|---|---|---|---|---|---|")
    for ds, h, n, mae, rmse, sec, frames in rows:
        print(f"| {ds} | {h} | {n} | {mae:.4f} | {rmse:.4f} | {sec:.2f} | {frames} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
