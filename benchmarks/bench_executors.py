"""Throughput of ``vpp4dc eval`` (VPP + OpenCV SGM) with each executor, and whether their outputs agree.

    python benchmarks/bench_executors.py [--frames 40] [--workers 2] [--only local,processes,ray-warm] [--repeat 3]

Makes ``--frames`` KITTI-DC frames from the two real ones in ``../shared/data/kitti_dc``
(the benchmark's 1216x352 crop at 10 horizontal offsets, each also mirrored: 40 distinct
frames; ground truth cropped alike, intrinsics shifted / mirrored with it; hints: 5 % of
the ground truth, seed 0) in a temporary folder, then runs :func:`vpp4dc.evaluation.runner.evaluate`
with ``vpp:sgm:random`` (``num_disparities`` 192, baseline 0.54 m, per-frame pictures on, as
``vpp4dc eval`` does) once per configuration, each into a fresh output folder:

* ``local``: in this process, OpenCV's default threads (the reference); ``local-1t``: the
  same with ``cv2.setNumThreads(1)``;
* ``processes``: ``--workers`` spawned processes, one thread each (the default);
  ``processes-dt``: the same with the libraries' default threads in each worker;
* ``ray-cold``: ``--executor ray`` as the CLI runs it (starts a local Ray with ``--workers``
  CPUs, shuts it down); ``ray-warm``: Ray already running (``ray.init(num_cpus=workers)``
  before the timer, as on a cluster one connects to with ``--address``).

For each it prints wall time, frames/s, the ratio to ``local``, and a small profile: the
mean compute time per frame (from the records: matcher + pipeline, without reading and
writing) and the CPU time the worker spent on it (``cpu_seconds``: when it is far below the
compute time, the worker was waiting for a core other processes held), the busy share (sum of per-frame compute / (workers x wall)), and the time to the
first finished frame (pool / Ray start-up + the first frame), and how busy the whole
machine was during the run (``/proc/stat``: all CPUs, the share at positive niceness, and
the share our matchers' CPU time accounts for; the rest is reading/writing frames and
every other process on the machine). Then it checks that every
executor wrote byte-identical pictures and depth maps (``--save-depth``) and the same
records (all but ``seconds``). The load average is printed at the start and the end.
Nothing asserts on time.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
KITTI = ROOT.parent / "shared" / "data" / "kitti_dc"


def make_frames(dest: Path, count: int) -> int:
    """Write ``count`` (<= 40) frames in the folder layout under ``dest``; return the count."""
    import cv2

    from vpp4dc.io import read_depth, read_image, write_depth, write_image

    sources = sorted(p for p in KITTI.glob("metric3d_kitti_demo_*") if p.is_dir())
    if not sources:
        raise SystemExit(f"needs the KITTI-DC frames of ../shared/data/kitti_dc (looked in {KITTI})")
    offsets = np.linspace(0, 26, 10).astype(int)
    made = 0
    for src in sources:
        rgb = read_image(src / "image.png")
        gt = read_depth(src / "groundtruth_depth.png", format="kitti")
        K = np.loadtxt(src / "intrinsics.txt").reshape(3, 3)
        h = rgb.shape[0]
        for left in offsets:
            for flip in (False, True):
                if made >= count:
                    return made
                img = np.ascontiguousarray(rgb[h - 352:, left:left + 1216])
                dep = np.ascontiguousarray(gt[h - 352:, left:left + 1216])
                fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2] - left, K[1, 2] - (h - 352)
                if flip:
                    img, dep, cx = cv2.flip(img, 1), cv2.flip(dep, 1), 1215 - cx
                name = f"{src.name[-10:]}_x{left:02d}{'_flip' if flip else ''}"
                write_image(dest / "image" / f"{name}.png", img)
                write_depth(dest / "gt" / f"{name}.png", dep, format="kitti")
                (dest / "intrinsics").mkdir(parents=True, exist_ok=True)
                (dest / "intrinsics" / f"{name}.txt").write_text(f"{fx} 0 {cx}\n0 {fy} {cy}\n0 0 1\n")
                made += 1
    return made


def cpu_jiffies() -> tuple[int, int, int] | None:
    """(busy at nice 0, busy niced, total) jiffies of the whole machine from /proc/stat (Linux)."""
    try:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    user, nice, system, idle, iowait, irq, softirq = fields[:7]
    steal = fields[7] if len(fields) > 7 else 0
    return user + system + irq + softirq + steal, nice, sum(fields[:8])


def compare(a: Path, b: Path) -> list[str]:
    """Files under ``a`` that differ in ``b`` (records compared without ``seconds``)."""
    diffs = []
    for f in sorted(a.rglob("*")):
        rel = f.relative_to(a)
        g = b / rel
        if not f.is_file() or rel.parts[0] == "report.html" or f.name.startswith("."):
            continue
        if not g.is_file():
            diffs.append(f"{rel} (missing)")
        elif f.suffix == ".json" and rel.parts[0] == "frames":
            ra, rb = json.loads(f.read_text()), json.loads(g.read_text())
            for key in ("seconds", "cpu_seconds"):
                ra.pop(key, None)
                rb.pop(key, None)
            if ra != rb:
                diffs.append(str(rel))
        elif f.suffix in (".png", ".npy") and not filecmp.cmp(f, g, shallow=False):
            diffs.append(str(rel))
    return diffs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", default="local,local-1t,processes,processes-dt,ray-cold,ray-warm",
                    help="comma-separated configurations to run")
    ap.add_argument("--repeat", type=int, default=1,
                    help="run the configurations this many times, interleaved, and report each one's best run")
    ap.add_argument("--keep", default=None, help="keep the data and outputs in this (new) folder")
    args = ap.parse_args()

    import cv2

    from vpp4dc.datasets import open_dataset
    from vpp4dc.evaluation.runner import MethodSpec, evaluate
    from vpp4dc.runs.executors import ProcessExecutor

    print(f"load average at start: {' '.join(f'{v:.2f}' for v in os.getloadavg())} "
          f"({os.cpu_count()} CPUs); python {sys.version.split()[0]}, OpenCV {cv2.__version__}, "
          f"cv2 default threads {cv2.getNumThreads()}")
    try:
        autogroup = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
        group = Path("/proc/self/autogroup").read_text().split()[0]
    except OSError:
        autogroup, group = False, ""
    if autogroup:
        print(f"sched_autogroup is on (this run: {group}): the kernel shares the CPUs between sessions first, "
              "so a busy other session (at any niceness) caps this run's share whatever the number of workers")
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="vpp4dc-bench-executors-"))
    work.mkdir(parents=True, exist_ok=True)
    n = make_frames(work / "data", args.frames)
    method = MethodSpec.parse('{"label": "sgm", "matcher": "sgm", "options": {"num_disparities": 192}}')
    configs = [c.strip() for c in args.only.split(",") if c.strip()]
    rows: list[dict[str, object]] = []
    default_threads = cv2.getNumThreads()
    for config in [c for _ in range(args.repeat) for c in configs]:  # interleaved repeats
        dataset = open_dataset(work / "data", "folder", baseline=0.54)
        out = work / f"out-{config}"
        shutil.rmtree(out, ignore_errors=True)
        first: list[float] = []
        kwargs: dict[str, object] = {}
        ray = None
        if config in ("local", "local-1t"):
            cv2.setNumThreads(1 if config == "local-1t" else default_threads)
            kwargs["executor"] = "local"
        elif config == "processes":
            kwargs["executor"] = ProcessExecutor(args.workers)
        elif config == "processes-dt":
            kwargs["executor"] = ProcessExecutor(args.workers, threads_per_worker=None)
        elif config in ("ray-cold", "ray-warm"):
            try:
                import ray
            except ImportError:
                print(f"{config}: skipped (pip install 'vpp4dc[ray]')")
                continue
            kwargs.update(executor="ray", workers=args.workers)
            if config == "ray-warm":
                ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False,
                         logging_level="ERROR")
        else:
            raise SystemExit(f"unknown configuration {config!r}")
        j0 = cpu_jiffies()
        t0 = time.perf_counter()
        summary = evaluate(dataset.loaders(), [method], out, progress=False, save_depth=True,
                           on_frame=lambda _name, first=first, t0=t0: first or first.append(time.perf_counter() - t0),
                           **kwargs)
        wall = time.perf_counter() - t0
        j1 = cpu_jiffies()
        machine = ((j1[0] - j0[0]) / max(j1[2] - j0[2], 1), (j1[1] - j0[1]) / max(j1[2] - j0[2], 1)) \
            if j0 and j1 else (float("nan"), float("nan"))
        cv2.setNumThreads(default_threads)
        if ray is not None and ray.is_initialized():
            ray.shutdown()
        recs = [json.loads(p.read_text()) for p in out.glob("frames/*/sgm.json")]
        secs = [r["seconds"] for r in recs]
        cpu = [r["cpu_seconds"] for r in recs]
        workers = 1 if config.startswith("local") else args.workers
        rows.append({"config": config, "wall": wall, "fps": n / wall, "compute": float(np.mean(secs)), "cpu": float(np.mean(cpu)),
                     "busy": sum(secs) / (workers * wall), "first": first[0] if first else float("nan"),
                     "ours": sum(cpu) / (wall * (os.cpu_count() or 1)), "machine": machine[0], "niced": machine[1],
                     "failures": len(summary.failures)})
        print(f"{config:13s} {n} frames in {wall:6.2f} s = {n / wall:5.2f} frames/s", flush=True)
    if args.repeat > 1:  # keep each configuration's best run (the least disturbed by other processes)
        every = {c: [f"{r['fps']:.2f}" for r in rows if r["config"] == c] for c in configs}
        print("frames/s of every run: " + "; ".join(f"{c} {', '.join(v)}" for c, v in every.items() if v))
        rows = [max((r for r in rows if r["config"] == c), key=lambda r: r["fps"]) for c in configs
                if any(r["config"] == c for r in rows)]
    base = next((r for r in rows if r["config"] == "local"), None)
    print(f"\n{n} frames 1216x352, vpp:sgm:random (num_disparities 192), {args.workers} workers\n")
    print("| executor | wall s | frames/s | x local | compute s/frame | CPU s/frame | busy | first frame s | machine busy | of it niced | our matchers | failures |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ratio = r["fps"] / base["fps"] if base else float("nan")  # type: ignore[operator]
        print(f"| {r['config']} | {r['wall']:.2f} | {r['fps']:.2f} | {ratio:.2f} | {r['compute']:.3f} | {r['cpu']:.3f} | "
              f"{r['busy']:.0%} | {r['first']:.2f} | {r['machine'] + r['niced']:.0%} | {r['niced']:.0%} | "
              f"{r['ours']:.0%} | {r['failures']} |")
    ref = work / f"out-{rows[0]['config']}" if rows else None
    for r in rows[1:]:
        diffs = compare(ref, work / f"out-{r['config']}")  # type: ignore[arg-type]
        print(f"outputs of {r['config']} vs {rows[0]['config']}: "
              f"{'byte-identical' if not diffs else f'{len(diffs)} differ, e.g. {diffs[:3]}'}")
    print(f"load average at end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
