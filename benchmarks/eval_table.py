"""One markdown table from the output folders of ``benchmarks/eval_trained.sh`` (or any ``vpp4dc eval``).

    python benchmarks/eval_table.py OUT [--methods a,b,c] [--split non_hint]

Rows: the sub-folders of ``OUT`` (``<dataset>-5pct``, ``<dataset>-500``, ...), in that order per
dataset; columns: the methods (default: all, in the order of the first folder). Cells:
``MAE / RMSE`` in metres from ``metrics.csv``; the best of each row is bold (MAE and RMSE
separately).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

ORDER = ("kitti_dc", "nyu_v2", "middlebury", "ddad_like")


def _key(folder: Path) -> tuple[int, bool, str]:
    ds = folder.name.rsplit("-", 1)[0]
    return (ORDER.index(ds) if ds in ORDER else len(ORDER), "5pct" not in folder.name, folder.name)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--methods", default=None, help="comma-separated labels (and their order)")
    ap.add_argument("--split", default="non_hint", choices=["non_hint", "all"])
    args = ap.parse_args(argv)
    folders = sorted((p for p in args.out.iterdir() if (p / "metrics.csv").is_file()), key=_key)
    if not folders:
        raise SystemExit(f"{args.out}: no metrics.csv below it")
    tables = {}
    for f in folders:
        with open(f / "metrics.csv", newline="") as fh:
            tables[f.name] = {r["method"]: r for r in csv.DictReader(fh)}
    methods = args.methods.split(",") if args.methods else list(next(iter(tables.values())))
    print("| dataset, hints | " + " | ".join(methods) + " |")
    print("|---|" + "---|" * len(methods))
    for name, rows in tables.items():
        vals = {m: (float(rows[m][f"{args.split}_mae"]), float(rows[m][f"{args.split}_rmse"]))
                for m in methods if m in rows}
        best_mae = min(v[0] for v in vals.values())
        best_rmse = min(v[1] for v in vals.values())
        frames = next(iter(rows.values()))["frames"]
        cells = []
        for m in methods:
            if m not in vals:
                cells.append("–")
                continue
            mae, rmse = vals[m]
            a = f"**{mae:.3f}**" if mae == best_mae else f"{mae:.3f}"
            b = f"**{rmse:.3f}**" if rmse == best_rmse else f"{rmse:.3f}"
            cells.append(f"{a} / {b}")
        print(f"| {name} ({frames}) | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
