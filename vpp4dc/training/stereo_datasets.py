"""Stereo training sets: left / right images with ground-truth disparity.

Readers for the standard layouts (``len(ds)``, ``ds.names()``, ``ds[i]`` / ``ds["name"]``,
iteration), each returning [`StereoFrame`][vpp4dc.training.stereo_datasets.StereoFrame] objects read lazily:

* **SceneFlow** ([`SceneFlowStereo`][vpp4dc.training.stereo_datasets.SceneFlowStereo]): ``frames_cleanpass|frames_finalpass/.../left/NAME.png``
  with ``.../right/NAME.png`` and ``disparity/.../left/NAME.pfm`` (FlyingThings3D, Monkaa and
  Driving share it; ``split="TRAIN"|"TEST"`` filters FlyingThings3D's folders).
* **Middlebury** ([`MiddleburyStereo`][vpp4dc.training.stereo_datasets.MiddleburyStereo]): every version the core Middlebury reader knows
  (2001 / 2003 / 2005-2006 / 2014), its ground-truth disparity and right view.
* **KITTI stereo 2012 / 2015** ([`KittiStereo`][vpp4dc.training.stereo_datasets.KittiStereo]): ``training/colored_0|image_2``,
  ``colored_1|image_3``, ``disp_occ|disp_occ_0`` (or ``noc``), uint16 PNG, disparity = value / 256.
* **Any folder** ([`FolderStereo`][vpp4dc.training.stereo_datasets.FolderStereo]): ``left/NAME.png|jpg``, ``right/NAME.png|jpg``,
  ``disparity/NAME.pfm|npy|npz|png`` (PNG: uint16 / 256).

[`open_stereo_dataset`][vpp4dc.training.stereo_datasets.open_stereo_dataset] picks the reader from the folder's content. Disparity is in pixels,
positive, left-referenced, 0 = unknown (NaN / inf / negative values in the files become 0).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import attrs
import numpy as np
from numpy.typing import NDArray

from vpp4dc.datasets.base import listing, open_reader, require_dir, require_file
from vpp4dc.errors import DataFileError, InputError, MissingFileError
from vpp4dc.io import read_depth, read_image

__all__ = [
    "STEREO_KINDS",
    "FolderStereo",
    "KittiStereo",
    "MiddleburyStereo",
    "SceneFlowStereo",
    "StereoDataset",
    "StereoFrame",
    "detect_stereo_kind",
    "open_stereo_dataset",
]

#: The layouts :func:`open_stereo_dataset` knows.
STEREO_KINDS: tuple[str, ...] = ("sceneflow", "middlebury", "kitti", "folder")

_IMAGE_EXT = (".png", ".jpg", ".jpeg")
_DISP_EXT = (".pfm", ".npy", ".npz", ".png")


@attrs.frozen(eq=False)
class StereoFrame:
    """One stereo pair with ground truth.

    Attributes:
        name: the frame's name within its dataset.
        left: ``(H, W, 3)`` uint8 RGB reference view.
        right: ``(H, W, 3)`` uint8 RGB target view (a point at ``x`` appears at ``x - d``).
        disparity: ``(H, W)`` float32 left disparity in pixels, 0 = unknown.
        source: the file the disparity was read from.
    """

    name: str
    left: NDArray[np.uint8]
    right: NDArray[np.uint8]
    disparity: NDArray[np.float32]
    source: str = ""

    @property
    def valid(self) -> NDArray[np.bool_]:
        """``(H, W)`` pixels with ground truth."""
        return self.disparity > 0


def _rgb(path: Path, what: str) -> NDArray[np.uint8]:
    require_file(path, what)
    img = read_image(path)
    if img.dtype != np.uint8:
        img = np.clip(np.rint(img.astype(np.float64) / 257.0), 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return np.ascontiguousarray(img[:, :, :3])


def _disparity(path: Path) -> NDArray[np.float32]:
    require_file(path, "ground-truth disparity")
    fmt = "kitti" if path.suffix.lower() == ".png" else None
    return read_depth(path, format=fmt)  # same encodings as depth: uint16/256 PNG, float files


def _frame(name: str, left: Path, right: Path, disp: Path) -> StereoFrame:
    lt = _rgb(left, "left image")
    rt = _rgb(right, "right image")
    d = _disparity(disp)
    if rt.shape != lt.shape:
        raise DataFileError(f"{right}: right image is {rt.shape[1]}x{rt.shape[0]} (WxH) but the left image "
                            f"{left.name} is {lt.shape[1]}x{lt.shape[0]}")
    if d.shape != lt.shape[:2]:
        raise DataFileError(f"{disp}: disparity is {d.shape[1]}x{d.shape[0]} (WxH) but the left image "
                            f"{left.name} is {lt.shape[1]}x{lt.shape[0]}")
    return StereoFrame(name, lt, rt, d, str(disp))


@attrs.define
class StereoDataset:
    """Base of the stereo readers: named frames, each read when asked for."""

    root: Path = attrs.field(converter=lambda p: Path(os.fspath(p)))
    _frames: dict[str, tuple[Path, Path, Path]] = attrs.field(factory=dict, init=False, repr=False)

    kind = ""

    def __attrs_post_init__(self) -> None:
        require_dir(self.root, f"{self.kind} dataset")
        found = self._discover()
        if not found:
            raise DataFileError(f"{self.root}: no {self.kind} stereo frames found; found {listing(self.root)}")
        self._frames = dict(found)

    def _discover(self) -> list[tuple[str, tuple[Path, Path, Path]]]:  # pragma: no cover - abstract
        raise NotImplementedError

    def _load(self, name: str) -> StereoFrame:
        left, right, disp = self._frames[name]
        return _frame(name, left, right, disp)

    def names(self) -> list[str]:
        """The frame names, in reading order."""
        return list(self._frames)

    def __len__(self) -> int:
        return len(self._frames)

    def __iter__(self) -> Iterator[StereoFrame]:
        for name in list(self._frames):
            yield self._load(name)

    def __getitem__(self, key: int | str) -> StereoFrame:
        if isinstance(key, str):
            if key not in self._frames:
                raise InputError(f"{self.root}: no frame named {key!r}")
            return self._load(key)
        names = self.names()
        try:
            return self._load(names[key])
        except IndexError:
            raise IndexError(f"frame index {key} out of range for {len(names)} frame(s)") from None


@attrs.define
class SceneFlowStereo(StereoDataset):
    """SceneFlow (FlyingThings3D, Monkaa, Driving): ``frames_<pass>/**/left/*.png`` + ``disparity/**/left/*.pfm``.

    Attributes:
        root: a folder holding ``frames_cleanpass`` (or ``frames_finalpass``) and ``disparity``,
            or a folder of such folders.
        render_pass: ``"cleanpass"`` or ``"finalpass"``.
        split: ``"TRAIN"``, ``"TEST"`` or None (all): keeps paths with that folder name.
    """

    render_pass: str = "cleanpass"
    split: str | None = None

    kind = "sceneflow"

    def _discover(self) -> list[tuple[str, tuple[Path, Path, Path]]]:
        if self.render_pass not in ("cleanpass", "finalpass"):
            raise InputError(f"render_pass: 'cleanpass' or 'finalpass', got {self.render_pass!r}")
        if self.split not in (None, "TRAIN", "TEST"):
            raise InputError(f"split: 'TRAIN', 'TEST' or None, got {self.split!r}")
        frames_dir = f"frames_{self.render_pass}"
        tops = sorted(p for p in [self.root, *self.root.iterdir()] if (p / frames_dir).is_dir())
        if not tops:
            raise MissingFileError(f"{self.root / frames_dir}: no {frames_dir} folder here or one level down "
                                   f"(found {listing(self.root)})")
        out = []
        for top in tops:
            for left in sorted((top / frames_dir).rglob("left/*.png")):
                rel = left.relative_to(top / frames_dir)
                if self.split is not None and self.split not in rel.parts:
                    continue
                right = top / frames_dir / rel.parent.parent / "right" / left.name
                disp = (top / "disparity" / rel).with_suffix(".pfm")
                name = str((top.relative_to(self.root) / rel.parent.parent / left.stem).as_posix()).lstrip("./")
                out.append((name, (left, right, disp)))
        return out


@attrs.define
class KittiStereo(StereoDataset):
    """KITTI stereo 2012 (``colored_0/1``, ``disp_occ``) or 2015 (``image_2/3``, ``disp_occ_0``).

    Attributes:
        root: the ``training`` folder or its parent.
        occluded: use ``disp_occ*`` (all pixels, default) instead of ``disp_noc*``.
    """

    occluded: bool = True

    kind = "kitti"

    def _discover(self) -> list[tuple[str, tuple[Path, Path, Path]]]:
        base = self.root / "training" if (self.root / "training").is_dir() else self.root
        which = "occ" if self.occluded else "noc"
        for lname, rname, dname in (("image_2", "image_3", f"disp_{which}_0"), ("colored_0", "colored_1", f"disp_{which}")):
            if (base / lname).is_dir():
                ddir = base / dname
                if not ddir.is_dir():
                    raise MissingFileError(f"{ddir}: disparity folder does not exist (found {listing(base)})")
                out = []
                for disp in sorted(ddir.glob("*.png")):  # ground truth exists for the _10 frames only
                    out.append((disp.stem, (base / lname / disp.name, base / rname / disp.name, disp)))
                return out
        raise MissingFileError(f"{base}: neither image_2/ (KITTI 2015) nor colored_0/ (KITTI 2012) exists "
                               f"(found {listing(base)})")


@attrs.define
class FolderStereo(StereoDataset):
    """Your own pairs: ``left/NAME.png|jpg``, ``right/NAME.png|jpg``, ``disparity/NAME.pfm|npy|npz|png``."""

    kind = "folder"

    def _discover(self) -> list[tuple[str, tuple[Path, Path, Path]]]:
        for sub in ("left", "right", "disparity"):
            if not (self.root / sub).is_dir():
                raise MissingFileError(f"{self.root / sub}: folder does not exist (a stereo folder needs left/, "
                                       f"right/ and disparity/; found {listing(self.root)})")
        out = []
        for left in sorted((self.root / "left").iterdir()):
            if left.suffix.lower() not in _IMAGE_EXT:
                continue
            rights = [self.root / "right" / (left.stem + e) for e in _IMAGE_EXT]
            rights = [p for p in rights if p.is_file()]
            disps = [p for p in (self.root / "disparity" / (left.stem + e) for e in _DISP_EXT) if p.is_file()]
            if not rights:
                raise MissingFileError(f"{self.root / 'right' / left.stem}.*: no right image for {left.name}")
            if not disps:
                raise MissingFileError(f"{self.root / 'disparity' / left.stem}.*: no disparity for {left.name} "
                                       f"(looked for {'/'.join(_DISP_EXT)})")
            if len(disps) > 1:
                raise DataFileError(f"{self.root / 'disparity'}: several disparity files for {left.stem!r}: "
                                    f"{[p.name for p in disps]}")
            out.append((left.stem, (left, rights[0], disps[0])))
        return out


@attrs.define
class MiddleburyStereo(StereoDataset):
    """Middlebury scenes (any version of [`vpp4dc.datasets.Middlebury`][vpp4dc.datasets.middlebury.Middlebury]) as stereo frames.

    ``gt_mask`` is passed to the core reader (``"all"`` keeps the evaluated area of 2001/2003).
    """

    gt_mask: str = "all"
    _reader: object = attrs.field(default=None, init=False, repr=False)

    kind = "middlebury"

    def _discover(self) -> list[tuple[str, tuple[Path, Path, Path]]]:
        from vpp4dc.datasets.middlebury import Middlebury

        self._reader = Middlebury(self.root, gt_mask=self.gt_mask)
        return [(n, (self.root, self.root, self.root)) for n in self._reader.names()]  # type: ignore[attr-defined]

    def _load(self, name: str) -> StereoFrame:
        s = self._reader.load(name)  # type: ignore[attr-defined]
        if s.right_image is None or s.gt_disparity is None:
            raise DataFileError(f"{s.source}: Middlebury scene without right view or disparity")
        return StereoFrame(name, s.image, s.right_image, s.gt_disparity.astype(np.float32), s.source)


_READERS: dict[str, type[StereoDataset]] = {
    "sceneflow": SceneFlowStereo,
    "middlebury": MiddleburyStereo,
    "kitti": KittiStereo,
    "folder": FolderStereo,
}


def detect_stereo_kind(path: str | os.PathLike[str]) -> str:
    """The stereo layout of a folder (see the module docs); DataFileError when none fits."""
    root = Path(os.fspath(path))
    require_dir(root, "stereo dataset")
    subs = [root, *(p for p in root.iterdir() if p.is_dir())]
    if any((p / "frames_cleanpass").is_dir() or (p / "frames_finalpass").is_dir() for p in subs):
        return "sceneflow"
    base = root / "training" if (root / "training").is_dir() else root
    if (base / "image_2").is_dir() or (base / "colored_0").is_dir():
        return "kitti"
    if (root / "left").is_dir() and (root / "disparity").is_dir():
        return "folder"
    from vpp4dc.datasets.middlebury import middlebury_version

    if any(middlebury_version(p) is not None for p in subs):
        return "middlebury"
    raise DataFileError(f"{root}: not a known stereo layout {STEREO_KINDS} (see vpp4dc.training.stereo_datasets); "
                        f"found {listing(root)}")


def open_stereo_dataset(path: str | os.PathLike[str], kind: str | None = None, **options: object) -> StereoDataset:
    """Open a stereo training set with the reader for ``kind`` (detected when None)."""
    if kind is None:
        kind = detect_stereo_kind(path)
    return open_reader(_READERS, STEREO_KINDS, kind, path, options)  # type: ignore[return-value]
