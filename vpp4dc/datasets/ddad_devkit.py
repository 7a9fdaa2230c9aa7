"""DDAD scenes as its devkit (TRI's DGP) lays them out, read by [`vpp4dc.datasets.DDAD`][vpp4dc.datasets.ddad.DDAD].

Layout (a scene folder, or a folder of scene folders such as ``ddad_train_val/``):

```text
<scene>/scene_<hash>.json          samples -> datum keys; datums with file names and poses
<scene>/calibration/<hash>.json    per sensor: names, intrinsics (fx, fy, cx, cy, skew),
                                   extrinsics (sensor -> vehicle: quaternion + translation)
<scene>/rgb/CAMERA_XX/<ts>.jpg|png
<scene>/point_cloud/LIDAR/<ts>.npz key "data": (N, >=3) x, y, z[, intensity], LiDAR frame, m
```

Each sample of the scene JSON is one frame, named ``<scene>_<camera>_<index>`` (4 digits).
Its camera-from-LiDAR transform is ``inv(E_camera) @ E_lidar`` from the calibration
(``calibration_key`` of the sample). For ``gt="accumulated"`` the sweeps of the ``sweeps``
nearest samples (this one included) are moved into this frame with the datums' world poses,
``inv(P_camera) @ P_lidar_j`` (quaternion ``qw, qx, qy, qz`` + translation ``x, y, z``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.datasets.base import listing, read_text_file
from vpp4dc.errors import DataFileError, InputError
from vpp4dc.geometry.camera import Extrinsics, Intrinsics

__all__ = ["DevkitFrame", "discover_scenes", "is_scene_folder", "pose_matrix", "scene_json"]


@attrs.frozen(eq=False)
class DevkitFrame:
    """One sample of a DDAD scene, for one camera.

    Attributes:
        image: the camera's image file.
        lidar: this sample's LiDAR ``.npz``.
        intrinsics: the camera's K.
        cam_from_lidar: camera-from-LiDAR transform of this sample (from the calibration).
        sweeps: ``((npz, 4x4 camera-from-that-LiDAR), ...)`` for accumulation, this sample first;
            empty when the scene has no poses.
        index: the sample's index in the scene.
    """

    image: Path
    lidar: Path
    intrinsics: Intrinsics
    cam_from_lidar: Extrinsics
    sweeps: tuple[tuple[Path, NDArray[np.float64]], ...] = ()
    index: int = 0


def scene_json(folder: Path) -> Path | None:
    """The scene JSON of a DDAD scene folder (``scene_*.json`` or ``scene.json``), or None."""
    found = sorted(folder.glob("scene_*.json")) + sorted(folder.glob("scene.json"))
    return found[0] if found and (folder / "calibration").is_dir() else None


def is_scene_folder(path: Path) -> bool:
    """Whether ``path`` is a DDAD scene folder (a scene JSON and ``calibration/``)."""
    return path.is_dir() and scene_json(path) is not None


def pose_matrix(pose: Any, where: str) -> NDArray[np.float64]:
    """4x4 from a DGP pose ``{"rotation": {qw, qx, qy, qz}, "translation": {x, y, z}}``."""
    try:
        q, t = pose["rotation"], pose["translation"]
        w, x, y, z = (float(q[k]) for k in ("qw", "qx", "qy", "qz"))
        tx, ty, tz = (float(t[k]) for k in ("x", "y", "z"))
    except (KeyError, TypeError, ValueError) as exc:
        raise DataFileError(f"{where}: a pose needs rotation qw, qx, qy, qz and translation x, y, z ({exc!r})") from None
    n = np.sqrt(w * w + x * x + y * y + z * z)
    if not np.isfinite([n, tx, ty, tz]).all() or n < 1e-9:
        raise DataFileError(f"{where}: degenerate pose quaternion ({w}, {x}, {y}, {z})")
    w, x, y, z = w / n, x / n, y / n, z / n
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, 3] = (tx, ty, tz)
    return m


def load_json(path: Path, what: str) -> Any:
    try:
        return json.loads(read_text_file(path, what))
    except json.JSONDecodeError as exc:
        raise DataFileError(f"{path}: {what} is not valid JSON ({exc})") from None


def read_calibration(path: Path, camera: str, lidar: str) -> tuple[Intrinsics, NDArray[np.float64]]:
    """``(K of camera, 4x4 camera-from-LiDAR)`` from a DGP calibration JSON."""
    cal = load_json(path, "DDAD calibration")
    try:
        names = list(cal["names"])
        intr, extr = cal["intrinsics"], cal["extrinsics"]
    except (KeyError, TypeError) as exc:
        raise DataFileError(f"{path}: calibration needs names, intrinsics, extrinsics ({exc!r})") from None
    for needed in (camera, lidar):
        if needed not in names:
            raise DataFileError(f"{path}: no sensor {needed!r} in the calibration (sensors: {names})")
    ci, li = names.index(camera), names.index(lidar)
    try:
        k = intr[ci]
        if abs(float(k.get("skew", 0.0))) > 1e-9:
            raise DataFileError(f"{path}: {camera} has skew {k['skew']}; only skew-free cameras are supported")
        K = Intrinsics(fx=k["fx"], fy=k["fy"], cx=k["cx"], cy=k["cy"])
    except (KeyError, TypeError, ValueError, IndexError, InputError) as exc:
        raise DataFileError(f"{path}: bad intrinsics for {camera} ({exc})") from None
    try:
        e_cam, e_lidar = extr[ci], extr[li]
    except (IndexError, TypeError) as exc:
        raise DataFileError(f"{path}: no extrinsics for {camera} / {lidar} ({exc})") from None
    cam_from_lidar = np.linalg.inv(pose_matrix(e_cam, str(path))) @ pose_matrix(e_lidar, str(path))
    return K, cam_from_lidar


def sample_datums(scene: dict[str, Any], where: Path, camera: str, lidar: str) -> list[tuple[str, dict[str, Any], dict[str, Any]]]:
    """``[(calibration_key, camera datum, lidar datum)]`` per sample holding both sensors."""
    try:
        by_key = {d["key"]: d for d in scene["data"]}
        samples = scene["samples"]
        out = []
        for s in samples:
            named = {by_key[k]["id"]["name"]: by_key[k]["datum"] for k in s["datum_keys"] if k in by_key}
            if camera in named and lidar in named:
                cam, pc = named[camera].get("image"), named[lidar].get("point_cloud")
                if cam is None or pc is None:
                    raise DataFileError(f"{where}: {camera} must be an image datum and {lidar} a point cloud")
                out.append((str(s["calibration_key"]), cam, pc))
    except (KeyError, TypeError, AttributeError) as exc:
        raise DataFileError(f"{where}: not a DGP scene JSON (data, samples, datum_keys, ...): {exc!r}") from None
    return out


def scene_frames(folder: Path, camera: str, lidar: str, sweeps: int) -> list[tuple[str, DevkitFrame]]:
    """The frames of one scene folder (DataFileError naming the broken file)."""
    path = scene_json(folder)
    assert path is not None
    scene = load_json(path, "DDAD scene")
    samples = sample_datums(scene, path, camera, lidar)
    if not samples:
        sensors = sorted({str(d["id"]["name"]) for d in scene["data"]
                          if isinstance(d, dict) and isinstance(d.get("id"), dict) and "name" in d["id"]})
        raise DataFileError(
            f"{path}: no sample holds both {camera!r} and {lidar!r} (sensors in this scene: {', '.join(sensors)})"
        )
    try:
        files = [(folder / cam["filename"], folder / pc["filename"]) for _, cam, pc in samples]
    except (KeyError, TypeError) as exc:
        raise DataFileError(f"{path}: a datum has no usable filename ({exc!r})") from None
    calibs: dict[str, tuple[Intrinsics, NDArray[np.float64]]] = {}
    frames = []
    lidar_poses = [pc.get("pose") for _, _, pc in samples]
    for i, (key, cam, _) in enumerate(samples):
        if key not in calibs:
            calibs[key] = read_calibration(folder / "calibration" / f"{key}.json", camera, lidar)
        K, cam_from_lidar = calibs[key]
        window: tuple[tuple[Path, NDArray[np.float64]], ...] = ()
        if cam.get("pose") is not None and all(p is not None for p in lidar_poses):
            world_from_cam = pose_matrix(cam["pose"], str(path))
            order = sorted(range(len(samples)), key=lambda j: (abs(j - i), j))[: max(sweeps, 1)]
            window = tuple(
                (files[j][1], np.linalg.inv(world_from_cam) @ pose_matrix(lidar_poses[j], str(path)))
                for j in order
            )
        ext = Extrinsics.from_matrix(cam_from_lidar)
        frames.append((f"{folder.name}_{camera}_{i:04d}", DevkitFrame(files[i][0], files[i][1], K, ext, window, i)))
    return frames


def discover_scenes(root: Path, camera: str, lidar: str = "LIDAR", sweeps: int = 3) -> list[tuple[str, DevkitFrame]]:
    """The frames of a scene folder or of the scene folders under ``root``.

    Raises:
        DataFileError: no scene folder, no sample holding ``camera`` and ``lidar``, or a
            broken scene / calibration JSON.
    """
    scenes = [root] if is_scene_folder(root) else sorted(p for p in root.iterdir() if is_scene_folder(p))
    if not scenes:
        raise DataFileError(f"{root}: no DDAD scene folder (scene_*.json + calibration/) here (found {listing(root)})")
    frames: list[tuple[str, DevkitFrame]] = []
    for folder in scenes:
        frames.extend(scene_frames(folder, camera, lidar, sweeps))
    return frames
