"""Seconds per frame of the shipped network `vpp-synth`: torch against ONNX Runtime, in one process.

    python benchmarks/bench_onnx_vpp_synth.py [--repeat 2] [--threads N] [--ddad]

The same virtual pair, hints and context for both (the KITTI DC frame cut to the benchmark's
1216x352 crop with 5 % of its ground truth as hints, or with ``--ddad`` the DDAD-like
1936x1216 frame with its real LiDAR; built by ``bench_vpp_synth.py``'s loaders): ``compute`` of
``create_matcher("raft-stereo", weights="vpp-synth")`` (torch, ``--threads`` intra-op threads)
and of ``create_matcher("onnx", model="vpp-synth")`` (the shipped ONNX file with the plugin's
session options, the same number of threads), median of ``--repeat`` runs after one warm-up.
Prints the ratio, the max |ONNX - torch| disparity and the load average. Nothing asserts on time.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _time(fn: Any, repeat: int) -> tuple[float, Any]:
    out = fn()  # warm-up
    runs = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        runs.append(time.perf_counter() - t)
    return statistics.median(runs), out


def main() -> None:
    from bench_vpp_synth import ddad_pair, kitti_pair  # the frames, one definition

    from vpp4dc.validation import process_cpus

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=process_cpus())
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--ddad", action="store_true", help="the DDAD-like frame instead of KITTI")
    args = p.parse_args()
    import onnxruntime as ort  # type: ignore[import-untyped]
    import torch

    from vpp4dc import AdaptivePattern, Pipeline, create_matcher
    from vpp4dc.completion.pipeline import hint_map
    from vpp4dc_torch.export import max_disparity_difference

    torch.set_num_threads(args.threads)
    rgb, sparse, rig = ddad_pair() if args.ddad else kitti_pair()
    matchers = {"torch": create_matcher("raft-stereo", weights="vpp-synth", device="cpu"),
                "onnxruntime": create_matcher("onnx", model="vpp-synth", threads=args.threads)}
    pipe = Pipeline(rig=rig, matcher=matchers["onnxruntime"], pattern=AdaptivePattern())
    pair = pipe.project(rgb, sparse)
    hints = hint_map(pair, pipe.hints_from_depth(sparse))  # what the pipeline hands the network
    context = pair.pad(np.ascontiguousarray(rgb), mode="edge").astype(np.float32)  # horizontal rig
    rows = {}
    for name, m in matchers.items():
        rows[name] = _time(lambda m=m: m.compute(pair.left, pair.right, context=context, hints=hints), args.repeat)
    diff = max_disparity_difference(rows["onnxruntime"][1], rows["torch"][1])
    print(f"frame {pair.left.shape[1]}x{pair.left.shape[0]} (padded virtual pair), {args.threads} threads, "
          f"torch {torch.__version__}, onnxruntime {ort.__version__} ({', '.join(getattr(matchers['onnxruntime'], 'providers'))}), "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs, median of {args.repeat}")
    for name, (sec, _) in rows.items():
        print(f"{name:<12} {sec:7.2f} s/frame")
    print(f"torch / onnxruntime = {rows['torch'][0] / rows['onnxruntime'][0]:.2f}; max |onnx - torch| = {diff:.2e} px")


if __name__ == "__main__":
    main()
