"""CPU seconds per frame of exported models in ONNX Runtime against the same torch matcher.

    python benchmarks/bench_onnx.py [--repeat 3] [--threads 2] [--cases raft-default,igev]

For each network and size, the torch matcher is exported (static shape, the benchmark size
rounded up to 32, iterations unrolled) into a temporary folder, then ``compute`` of the
``onnx`` matcher and of the torch matcher run on the same random pair: median of
``--repeat`` runs after one warm-up, both with ``--threads`` intra-op threads. Also printed:
the max |onnx - torch| in pixels over pixels finite in both, and a same-process baseline (a
float32 1024^2 matrix product in numpy) so rows can be compared across machines. Weights: the
reference random checkpoints in ../shared/reference (speed does not depend on their values).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

REF = Path(__file__).resolve().parents[1].parent / "shared" / "reference"

CASES = {
    "raft-default": ("raft-stereo", {"iters": 12}, "raftstereo-default.random.pth"),
    "raft-realtime": ("raft-stereo", {"iters": 7, "config": "realtime"}, "raftstereo-realtime.random.pth"),
    "raft-context": ("raft-stereo", {"iters": 12, "context_variant": True}, "raftstereo-default.random.pth"),
    "igev": ("igev-stereo", {"iters": 12}, "igev-stereo.random.pth"),
}
SIZES = [(256, 1216), (240, 320)]


def _time(fn, repeat: int) -> float:
    fn()  # warm-up
    runs = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t)
    return statistics.median(runs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--cases", default="raft-default,raft-realtime,igev")
    p.add_argument("--sizes", default=",".join(f"{h}x{w}" for h, w in SIZES), help="HxW,HxW")
    args = p.parse_args()
    import onnxruntime as ort
    import torch
    from vpp4dc_torch.export import export_onnx

    from vpp4dc.matching.registry import create_matcher

    torch.set_num_threads(args.threads)
    a = np.random.default_rng(0).standard_normal((1024, 1024)).astype(np.float32)
    base = _time(lambda: a @ a, 10)
    print(f"torch {torch.__version__}, onnxruntime {ort.__version__}, {args.threads} threads, "
          f"load avg {os.getloadavg()[0]:.2f}; baseline 1024^2 float32 matmul {base * 1e3:.2f} ms")
    print(f"{'network':<26} {'size':>9} {'torch s':>8} {'onnx s':>8} {'torch/onnx':>10} {'max diff px':>11} {'export s':>8}")
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    g = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.cases.split(","):
            name, options, weights = CASES[case]
            path = REF / weights
            if not path.exists():
                print(f"{case:<26} skipped: {path} missing")
                continue
            for h, w in sizes:
                eh, ew = -(-h // 32) * 32, -(-w // 32) * 32
                opts = {k: v for k, v in options.items() if k != "iters"}
                res = export_onnx(name, weights=path, height=eh, width=ew, iters=options["iters"], options=opts,
                                  output=Path(tmp) / f"{case}-{h}x{w}.onnx")
                on = create_matcher("onnx", model=str(res.model), threads=args.threads)
                tm = create_matcher(name, weights=str(path), device="cpu", **options)
                left = g.uniform(0, 255, (h, w, 3)).astype(np.float32)
                right, ctx = np.roll(left, -8, axis=1), g.uniform(0, 255, (h, w, 3)).astype(np.float32)
                t_torch = _time(lambda m=tm, a=left, b=right, c=ctx: m.compute(a, b, context=c), args.repeat)
                t_onnx = _time(lambda m=on, a=left, b=right, c=ctx: m.compute(a, b, context=c), args.repeat)
                da, db = on.compute(left, right, context=ctx), tm.compute(left, right, context=ctx)
                both = np.isfinite(da) & np.isfinite(db)
                diff = float(np.abs(da - db)[both].max()) if both.any() else float("nan")
                print(f"{case + ' ' + str(options['iters']) + ' it':<26} {f'{h}x{w}':>9} {t_torch:8.2f} {t_onnx:8.2f} "
                      f"{t_torch / t_onnx:10.2f} {diff:11.2e} {res.seconds:8.1f}", flush=True)
                res.model.unlink()
    print(f"load avg at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
