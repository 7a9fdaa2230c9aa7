"""The KITTI Depth Completion benchmark's own folder trees (as downloaded), and its submission format.

Three layouts, all read by [`vpp4dc.datasets.KittiDC`][vpp4dc.datasets.kitti_dc.KittiDC] (``--kind kitti_dc``, detected):

1. A *selection* folder, ``depth_selection/val_selection_cropped`` or
   ``depth_selection/test_depth_completion_anonymous``:

   ```text
   val_selection_cropped/image/2011_09_26_drive_0002_sync_image_0000000005_image_02.png
   val_selection_cropped/velodyne_raw/2011_09_26_drive_0002_sync_velodyne_raw_0000000005_image_02.png
   val_selection_cropped/groundtruth_depth/2011_09_26_drive_0002_sync_groundtruth_depth_0000000005_image_02.png
   val_selection_cropped/intrinsics/2011_09_26_drive_0002_sync_image_0000000005_image_02.txt
   test_depth_completion_anonymous/{image,velodyne_raw,intrinsics}/0000000000.png|.txt
   ```

   Files are matched by name once the folder's token (``_image_``, ``_velodyne_raw_``,
   ``_groundtruth_depth_``) is removed: the frame above is
   ``2011_09_26_drive_0002_sync_0000000005_image_02``; a test frame keeps its number.
   ``intrinsics/*.txt`` holds the 3x3 K of the (already 1216x352) image as 9 numbers.

2. The training / validation trees:

```text
    data_depth_velodyne/{train,val}/<drive>/proj_depth/velodyne_raw/image_0{2,3}/<frame>.png
    data_depth_annotated/{train,val}/<drive>/proj_depth/groundtruth/image_0{2,3}/<frame>.png
    <raw>/<date>/<drive>/image_0{2,3}/data/<frame>.png       (the KITTI raw images)
    <raw>/<date>/calib_cam_to_cam.txt                          (P_rect_02 / P_rect_03 give K)

``<raw>`` is ``raw_root=`` or, by default, the folder holding ``data_depth_velodyne``
(or its ``kitti_raw/`` / ``raw/`` sub-folder); ``data_rgb/{train,val}/<drive>/image_0X/data``
beside the depth trees is also accepted for the images. Open ``data_depth_velodyne`` (or
``data_depth_annotated``, a split, or one drive); with both splits present ``split="val"``
is read unless ``split="train"``. Frames are named ``<drive>_<frame>_image_0X``; when the
annotated tree exists, only frames with ground truth are listed.
```

A frame one of whose files is missing is still listed, and loading it raises
MissingFileError naming the file (so ``eval`` records it as failed and goes on); when no
frame of a train / val tree has its raw image, opening the tree fails instead.

``velodyne_raw`` is always the sparse input when present (the benchmark's protocol). The test
split has no ground truth (``gt_depth`` all zeros). [`submission_paths`][vpp4dc.datasets.kitti_dc_official.submission_paths] and
[`write_submission`][vpp4dc.datasets.kitti_dc_official.write_submission] write predictions the way the benchmark's server takes them.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.datasets.base import listing, read_text_file, require_dir
from vpp4dc.errors import DataFileError, InputError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.io import write_depth

__all__ = [
    "KittiFrameFiles",
    "KITTI_SPLITS",
    "SELECTION_FOLDERS",
    "discover_official",
    "is_official_layout",
    "read_calib_cam_to_cam",
    "SUBMISSION_FOLDER",
    "dataset_submission",
    "submission_folder",
    "submission_paths",
    "write_submission",
]

#: Sub-folders of a selection folder (``image`` is required, and one of the depth folders).
SELECTION_FOLDERS: tuple[str, ...] = ("image", "velodyne_raw", "groundtruth_depth", "intrinsics")
#: The splits of the training / validation trees.
KITTI_SPLITS: tuple[str, ...] = ("train", "val")
VELODYNE_TREE = "data_depth_velodyne"
ANNOTATED_TREE = "data_depth_annotated"
CAMERAS = ("image_02", "image_03")
#: Largest depth a KITTI uint16 PNG can hold (65535 / 256 m).
KITTI_MAX_DEPTH = 65535 / 256.0


@attrs.frozen
class KittiFrameFiles:
    """The files of one KITTI DC frame.

    Attributes:
        image: the RGB image.
        gt: ground-truth depth PNG (uint16 / 256), or None (test split).
        velodyne: the sparse LiDAR PNG (uint16 / 256), or None.
        intrinsics: a K text file (9 numbers), or None when ``calib`` gives K.
        calib: a KITTI raw ``calib_cam_to_cam.txt``, or None.
        camera: ``"02"`` or ``"03"`` (which ``P_rect_0X`` of ``calib``).
        missing: why the frame cannot be read (a file of the frame that does not exist); the
            reader raises MissingFileError with the first when the frame is loaded, so a run
            records that frame as failed and goes on.
    """

    image: Path
    gt: Path | None = None
    velodyne: Path | None = None
    intrinsics: Path | None = None
    calib: Path | None = None
    camera: str = "02"
    missing: tuple[str, ...] = ()


# --------------------------------------------------------------------------- detection


def is_selection_folder(root: Path) -> bool:
    """Whether ``root`` is a ``val_selection_cropped`` / ``test_depth_completion_anonymous`` folder."""
    return (root / "image").is_dir() and any(
        (root / f).is_dir() for f in ("velodyne_raw", "groundtruth_depth")
    )


def drive_dirs(root: Path) -> list[Path]:
    """The drive folders (with ``proj_depth/``) at, under or two levels under ``root`` (sorted)."""
    if (root / "proj_depth").is_dir():
        return [root]
    found = [p.parent for p in root.glob("*/proj_depth") if p.is_dir()]
    if not found:
        found = [p.parent for p in root.glob("*/*/proj_depth") if p.is_dir()]
    return sorted(found)


def is_official_layout(root: Path) -> bool:
    """Whether ``root`` is one of the benchmark's trees (module docs), or ``depth_selection``."""
    if not root.is_dir():
        return False
    if is_selection_folder(root) or any(is_selection_folder(p) for p in selection_children(root)):
        return True
    return bool(drive_dirs(root))


def selection_children(root: Path) -> list[Path]:
    names = ("val_selection_cropped", "test_depth_completion_anonymous")
    return [root / n for n in names if (root / n).is_dir()]


# --------------------------------------------------------------------------- selection folders


def frame_key(stem: str, token: str) -> str:
    """The frame name of a selection file: its stem without the first ``_token_``."""
    marker = f"_{token}_"
    return stem.replace(marker, "_", 1) if marker in stem else stem


def token_files(folder: Path, token: str, suffix: str = ".png") -> dict[str, Path]:
    """``{frame name: file}`` of a selection sub-folder (DataFileError when two files share a name)."""
    if not folder.is_dir():
        return {}
    out: dict[str, Path] = {}
    for p in sorted(folder.glob(f"*{suffix}")):
        if not p.is_file():
            continue
        key = frame_key(p.stem, token)
        if key in out:
            raise DataFileError(f"{folder}: {out[key].name} and {p.name} are the same frame {key!r}")
        out[key] = p
    return out


def discover_selection(root: Path) -> list[tuple[str, KittiFrameFiles]]:
    """The frames of a selection folder, matched by name (a frame lacking a file records it in ``missing``)."""
    folders = {
        "image": token_files(root / "image", "image"),
        "velodyne_raw": token_files(root / "velodyne_raw", "velodyne_raw"),
        "groundtruth_depth": token_files(root / "groundtruth_depth", "groundtruth_depth"),
        "intrinsics": token_files(root / "intrinsics", "image", ".txt"),
    }
    images = folders["image"]
    if not images:
        raise DataFileError(f"{root / 'image'}: no .png image in the KITTI DC selection folder")
    if not folders["velodyne_raw"] and not folders["groundtruth_depth"]:
        raise DataFileError(f"{root}: no .png in velodyne_raw/ or groundtruth_depth/ (found {listing(root)})")
    if not folders["intrinsics"]:
        raise DataFileError(f"{root / 'intrinsics'}: the selection folder needs intrinsics/*.txt (3x3 K per frame)")
    present = {sub: files for sub, files in folders.items() if files}
    names = sorted(set().union(*present.values()))
    frames = []
    for n in names:
        missing = tuple(
            f"{root / sub}: no file for frame {n!r} (files are matched by name across "
            f"{', '.join(f'{p}/' for p in present)})"
            for sub, files in present.items() if n not in files
        )
        frames.append((n, KittiFrameFiles(
            image=images.get(n, root / "image" / f"{n}.png"),
            gt=folders["groundtruth_depth"].get(n),
            velodyne=folders["velodyne_raw"].get(n),
            intrinsics=folders["intrinsics"].get(n),
            missing=missing,
        )))
    if all(f.missing for _, f in frames):  # the folders do not match at all: not a few lost files
        raise DataFileError(f"{root}: no frame has all its files, e.g. {frames[0][1].missing[0]}")
    return frames


# --------------------------------------------------------------------------- train / val trees


def tree_top(drive: Path) -> Path | None:
    """The ``data_depth_velodyne`` / ``data_depth_annotated`` folder above ``drive``, if any."""
    for parent in (drive.parent, drive.parent.parent):
        if parent.name in (VELODYNE_TREE, ANNOTATED_TREE):
            return parent
    return None


def twin_drive(drive: Path) -> Path | None:
    """The same drive in the other tree (``data_depth_annotated`` for ``data_depth_velodyne``)."""
    top = tree_top(drive)
    if top is None:
        return None
    other = ANNOTATED_TREE if top.name == VELODYNE_TREE else VELODYNE_TREE
    return top.parent / other / drive.relative_to(top)


def raw_candidates(drive: Path, raw_root: Path | None) -> list[Path]:
    """Where the raw ``<date>/<drive>`` folders may lie, in the order they are tried."""
    if raw_root is not None:
        return [raw_root]
    top = tree_top(drive)
    base = top.parent if top is not None else drive.parent
    return [base, base / "kitti_raw", base / "raw", base / "data_raw"]


def raw_image(drive: Path, camera: str, frame: str, raw_root: Path | None) -> tuple[Path, Path | None]:
    """``(image, calib_cam_to_cam.txt or None)`` of one frame (MissingFileError-like DataFileError)."""
    date = drive.name[:10]
    tried = []
    for base in raw_candidates(drive, raw_root):
        img = base / date / drive.name / camera / "data" / f"{frame}.png"
        tried.append(img)
        if img.is_file():
            calib = base / date / "calib_cam_to_cam.txt"
            return img, calib if calib.is_file() else None
    top = tree_top(drive)
    if top is not None:
        img = top.parent / "data_rgb" / drive.parent.name / drive.name / camera / "data" / f"{frame}.png"
        tried.append(img)
        if img.is_file():
            calib = top.parent / "data_rgb" / date / "calib_cam_to_cam.txt"
            return img, calib if calib.is_file() else None
    raise DataFileError(
        f"{drive}: no raw KITTI image for frame {frame} of {camera}; looked for "
        f"{', '.join(str(t) for t in tried[:3])} (set raw_root= to the folder holding <date>/<drive>/)"
    )


def depth_pngs(drive: Path | None, sub: str, camera: str) -> dict[str, Path] | None:
    """``{frame: png}`` of ``drive/proj_depth/sub/camera``; None when that folder does not exist."""
    if drive is None:
        return None
    folder = drive / "proj_depth" / sub / camera
    if not folder.is_dir():
        return None
    return {p.stem: p for p in sorted(folder.glob("*.png")) if p.is_file()}


def discover_drive(drive: Path, raw_root: Path | None) -> list[tuple[str, KittiFrameFiles]]:
    """The frames of one drive folder (both cameras), pairing velodyne_raw and groundtruth."""
    twin = twin_drive(drive)
    frames: list[tuple[str, KittiFrameFiles]] = []
    for camera in CAMERAS:
        velo = depth_pngs(drive, "velodyne_raw", camera) or depth_pngs(twin, "velodyne_raw", camera)
        gt = depth_pngs(drive, "groundtruth", camera) or depth_pngs(twin, "groundtruth", camera)
        if velo is None and gt is None:
            continue
        stems = sorted(set(gt) & set(velo)) if (velo is not None and gt is not None) else sorted(velo or gt or {})
        for stem in stems:
            try:
                img, calib = raw_image(drive, camera, stem, raw_root)
                missing: tuple[str, ...] = ()
            except DataFileError as exc:
                img, calib, missing = drive / camera / f"{stem}.png", None, (str(exc),)
            files = KittiFrameFiles(
                image=img,
                gt=None if gt is None else gt[stem],
                velodyne=None if velo is None else velo[stem],
                calib=calib,
                camera=camera[-2:],
                missing=missing,
            )
            frames.append((f"{drive.name}_{stem}_{camera}", files))
    return frames


def pick_split(root: Path, split: str | None) -> Path:
    """``root/split`` when ``root`` holds both splits (``val`` by default), else ``root``."""
    present = [s for s in KITTI_SPLITS if (root / s).is_dir()]
    if not present:
        if split is not None:
            raise InputError(f"split={split!r}: {root} has no train/ or val/ folder")
        return root
    if split is None:
        split = "val" if "val" in present else present[0]
    if split not in KITTI_SPLITS:
        raise InputError(f"split: expected one of {KITTI_SPLITS}, got {split!r}")
    if split not in present:
        raise DataFileError(f"{root / split}: split folder does not exist (found {listing(root)})")
    return root / split


def discover_official(
    root: Path, *, split: str | None = None, raw_root: str | os.PathLike[str] | None = None
) -> list[tuple[str, KittiFrameFiles]]:
    """The frames of one of the benchmark's trees (module docs), in name order.

    Raises:
        DataFileError: ``depth_selection`` itself (open one of its folders), unmatched files,
            missing raw images or intrinsics.
    """
    require_dir(root, "KITTI DC")
    if is_selection_folder(root):
        if split is not None:
            raise InputError(f"split={split!r}: {root} is a selection folder, it has no splits")
        return discover_selection(root)
    children = [p for p in selection_children(root) if is_selection_folder(p)]
    if children:
        raise DataFileError(
            f"{root}: a KITTI depth_selection folder; open one of its folders: "
            + ", ".join(str(c) for c in children)
        )
    base = pick_split(root, split)
    raw = None if raw_root is None else Path(os.fspath(raw_root))
    frames: list[tuple[str, KittiFrameFiles]] = []
    for drive in drive_dirs(base):
        frames.extend(discover_drive(drive, raw))
    if not frames:
        raise DataFileError(
            f"{base}: no <drive>/proj_depth/{{velodyne_raw,groundtruth}}/image_0X/*.png here "
            f"(found {listing(base)})"
        )
    if all(f.missing for _, f in frames):  # a wrong raw_root, not a few lost files
        raise DataFileError(frames[0][1].missing[0])
    return sorted(frames, key=lambda f: f[0])


def read_calib_cam_to_cam(path: Path, camera: str = "02") -> Intrinsics:
    """The rectified camera's K from a KITTI raw ``calib_cam_to_cam.txt`` (``P_rect_<camera>``)."""
    text = read_text_file(path, "KITTI calibration")
    key = f"P_rect_{camera}:"
    for line in text.splitlines():
        if line.startswith(key):
            try:
                values = [float(v) for v in line[len(key):].split()]
            except ValueError:
                break
            if len(values) != 12:
                break
            P = np.asarray(values).reshape(3, 4)
            try:
                return Intrinsics(fx=P[0, 0], fy=P[1, 1], cx=P[0, 2], cy=P[1, 2])
            except InputError as exc:
                raise DataFileError(f"{path}: bad {key[:-1]} ({exc})") from None
    raise DataFileError(f"{path}: no line '{key} <12 numbers>' (the 3x4 rectified projection)")


# --------------------------------------------------------------------------- submission

#: The sub-folder of ``complete --input-folder OUT`` that receives the benchmark submission.
SUBMISSION_FOLDER = "submission"


def submission_folder(root: str | os.PathLike[str], out_dir: str | os.PathLike[str]) -> dict[str, Path] | None:
    """Where ``complete --input-folder ROOT -o OUT`` writes each frame for the benchmark, when
    ``ROOT`` is a selection folder (``test_depth_completion_anonymous`` or
    ``val_selection_cropped``); None for any other folder.

    Files go to ``OUT/submission/`` (``SUBMISSION_FOLDER``), named as the frame's input: its
    ``velodyne_raw`` file (the test split: ``0000000000.png``, the name of every input), or its
    ``groundtruth_depth`` file where there is one (``val_selection_cropped``: the devkit's
    ``evaluate_depth`` opens the prediction named as each ground-truth file).

    Returns:
        ``{frame name: OUT/submission/<name>.png}`` (see [`submission_paths`][vpp4dc.datasets.kitti_dc_official.submission_paths]).
    """
    base = Path(os.fspath(root))
    if not base.is_dir() or not is_selection_folder(base):
        return None
    sources = {name: files.gt or files.velodyne or files.image for name, files in discover_selection(base)}
    return submission_paths(sources, Path(os.fspath(out_dir)) / SUBMISSION_FOLDER)



def dataset_submission(dataset: object, out_dir: str | os.PathLike[str]) -> tuple[dict[str, Path] | None, str | None]:
    """``(targets, note)`` of ``complete --input-folder``: the
    [`submission_folder`][vpp4dc.datasets.kitti_dc_official.submission_folder] of a KITTI DC reader opened on a selection
    folder (None for any other dataset), and a note when one cannot be written: a crop that
    changes the image size (``crop="paper"``), since the benchmark takes predictions of the
    input's size."""
    root = getattr(dataset, "root", None)
    if getattr(dataset, "kind", None) != "kitti_dc" or root is None:
        return None, None
    if getattr(dataset, "crop", "benchmark") == "paper":
        return None, ("vpp4dc complete: note: no KITTI submission folder: crop 'paper' makes the frames "
                      "1216x240, the benchmark takes the inputs' 1216x352")
    return submission_folder(root, out_dir), None


def submission_paths(sources: Mapping[str, str | os.PathLike[str]] | Iterable[tuple[str, str]],
                     out_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """Where each frame's prediction goes in a benchmark submission folder.

    The benchmark takes one uint16 PNG per input, named as the input (``velodyne_raw`` /
    ``image`` file names are the same in ``test_depth_completion_anonymous``).

    Args:
        sources: ``{frame name: input file}`` (e.g. ``sample.info["velodyne_raw"]`` or
            ``sample.source``); only the file name is used.
        out_dir: the submission folder.

    Returns:
        ``{frame name: out_dir / <input file name>.png}``.

    Raises:
        InputError: two frames would write the same file.
    """
    out = Path(os.fspath(out_dir))
    items = sources.items() if isinstance(sources, Mapping) else sources
    paths: dict[str, Path] = {}
    seen: dict[str, str] = {}
    for name, src in items:
        file_name = Path(os.fspath(src)).stem + ".png"
        if file_name in seen:
            raise InputError(f"frames {seen[file_name]!r} and {name!r} would both write {file_name}")
        seen[file_name] = name
        paths[name] = out / file_name
    return paths


def write_submission(depth: NDArray[np.floating], path: str | os.PathLike[str],
                     shape: tuple[int, int] | None = None) -> Path:
    """Write one prediction as the benchmark takes it: uint16 PNG, value = round(depth m x 256).

    Args:
        depth: ``(H, W)`` depth in metres; 0 / NaN / inf / negative are written as 0 (the
            devkit then fills them), depths above 255.996 m are clipped to 65535.
        path: the ``.png`` to write (its folder is created).
        shape: the ``(H, W)`` the benchmark expects (the input's size); a different size
            raises InputError.

    Same encoding as [`vpp4dc.io.write_depth`][vpp4dc.io.write_depth] with ``format="kitti"`` (atomic write,
    valid depths never round to 0), after clipping to 255.996 m.

    Raises:
        InputError: not 2-D, or not of ``shape``.
        OutputError: the file cannot be written.
    """
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2 or d.size == 0:
        raise InputError(f"depth: expected a non-empty (H, W) map, got shape {d.shape}")
    if shape is not None and tuple(d.shape) != tuple(shape):
        raise InputError(f"depth: is {d.shape[1]}x{d.shape[0]} (WxH) but the input is {shape[1]}x{shape[0]}")
    d = np.where(np.isfinite(d) & (d > 0), np.minimum(d, KITTI_MAX_DEPTH), 0.0)
    out = Path(os.fspath(path))
    if out.suffix.lower() != ".png":
        raise InputError(f"{out}: a KITTI submission file must be a .png")
    return write_depth(out, d, format="kitti")
