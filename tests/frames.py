"""Small frames as files, shared by the CLI tests (imported as ``from frames import ...``)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from vpp4dc.io import write_depth, write_image


def write_png(path: Path, array: np.ndarray) -> Path:
    """``array`` encoded as a PNG by OpenCV, bytes as they are (no checks: for hostile inputs)."""
    ok, buf = cv2.imencode(".png", array)
    assert ok
    path.write_bytes(buf.tobytes())
    return path


def plane_hints(h: int, w: int, *, seed: int = 0, count: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """``(rgb uint8 (h, w, 3), sparse float32 (h, w) metres)``: ``count`` random hints of a plane
    slanted from 2 m (left) to 3 m (right), a random-texture image."""
    from vpp4dc.datasets.hint_sampling import sample_random_hints

    g = np.random.default_rng(seed)
    image = g.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = np.broadcast_to(2.0 + np.arange(w, dtype=np.float32)[None, :] / w, (h, w)).astype(np.float32)
    sparse, _ = sample_random_hints(depth.copy(), count=count, seed=seed)
    return image, sparse


def plane_frame_files(root: Path) -> dict[str, np.ndarray]:
    """A 48x80 frame of a slanted plane (3..4 m), f = 100 px, 150 hints, written under ``root``:
    ``image/frame0.png``, ``gt/frame0.png``, ``sparse/frame0.png`` (KITTI uint16) and
    ``intrinsics.txt``. Returns the arrays (``image``, ``depth``, ``sparse``)."""
    g = np.random.default_rng(3)
    h, w = 48, 80
    image = g.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = np.broadcast_to(3.0 + np.arange(w, dtype=np.float32)[None, :] / w, (h, w)).astype(np.float32)
    sparse = np.zeros_like(depth)
    idx = g.choice(depth.size, 150, replace=False)
    sparse.flat[idx] = depth.flat[idx]
    write_image(root / "image" / "frame0.png", image)
    write_depth(root / "gt" / "frame0.png", depth, format="kitti")
    write_depth(root / "sparse" / "frame0.png", sparse, format="kitti")
    (root / "intrinsics.txt").write_text("100 0 40\n0 100 24\n0 0 1\n")
    return {"image": image, "depth": depth, "sparse": sparse}
