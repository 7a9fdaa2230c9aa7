"""Helpers shared by the dataset readers (not public API)."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar

import attrs
import cv2
import numpy as np
from numpy.typing import NDArray

from vpp4dc.datasets.hint_sampling import HintSampling, sample_random_hints, sample_scanline_hints
from vpp4dc.datasets.sample import DatasetSample
from vpp4dc.errors import DataFileError, InputError, MissingFileError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.io import read_intrinsics

#: Hint samplers a reader can use when a dataset has no real sparse input.
HINT_METHODS: tuple[str, ...] = ("random", "scanlines")


def as_path(value: str | os.PathLike[str]) -> Path:
    return Path(os.fspath(value))


def require_dir(path: Path, what: str) -> Path:
    """``path`` must be an existing directory (MissingFileError / DataFileError naming it)."""
    if not path.exists():
        raise MissingFileError(f"{path}: {what} folder does not exist")
    if not path.is_dir():
        raise DataFileError(f"{path}: {what} must be a folder, found a file")
    return path


def require_file(path: Path, what: str) -> Path:
    if not path.exists():
        raise MissingFileError(f"{path}: no such file ({what})")
    if path.is_dir():
        raise DataFileError(f"{path}: {what} must be a file, found a folder")
    return path


def listing(path: Path, limit: int = 12) -> str:
    """A short description of a folder's content for error messages."""
    try:
        entries = sorted(p.name + ("/" if p.is_dir() else "") for p in path.iterdir())
    except OSError:
        return "(unreadable)"
    if not entries:
        return "nothing (empty folder)"
    shown = ", ".join(entries[:limit])
    more = f", ... ({len(entries)} entries)" if len(entries) > limit else ""
    return shown + more


def frame_dirs(root: Path, is_frame: Callable[[Path], bool], what: str) -> list[Path]:
    """``[root]`` when ``root`` itself is a frame folder, else its frame sub-folders (sorted)."""
    require_dir(root, "dataset")
    if is_frame(root):
        return [root]
    found = sorted(p for p in root.iterdir() if p.is_dir() and is_frame(p))
    if not found:
        raise DataFileError(
            f"{root}: no {what} here or in its sub-folders; found {listing(root)}"
        )
    return found


def read_text_file(path: Path, what: str) -> str:
    """The UTF-8 text of ``path``; MissingFileError / DataFileError (binary junk, unreadable) naming it."""
    require_file(path, what)
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFileError(f"{path}: {what} cannot be read as text ({exc})") from None


def read_intrinsics_file(path: Path) -> Intrinsics:
    """Read intrinsics from a text file: [`vpp4dc.io.read_intrinsics`][vpp4dc.io.read_intrinsics] (a 3x3 K as 9
    numbers on one line or three, ``fx fy cx cy``, or a VOID-style ``calibration.json``).

    Raises:
        MissingFileError: no such file.
        DataFileError: anything else wrong with it (the message names the path).
    """
    return read_intrinsics(path)


def read_grey(path: Path, what: str) -> NDArray[Any]:
    """Read a single-channel 8- or 16-bit image (masks, 8-bit disparity maps) as stored.

    Palette and RGB files whose three channels are equal (grey palettes) are reduced to one
    channel holding the grey *value*; a truly coloured file raises DataFileError.
    """
    require_file(path, what)
    data = np.fromfile(path, dtype=np.uint8)
    if data.size == 0:
        raise DataFileError(f"{path}: file is empty (0 bytes)")
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataFileError(f"{path}: cannot be decoded as an image ({data.size} bytes)")
    if img.dtype not in (np.uint8, np.uint16):
        raise DataFileError(f"{path}: {what} must be an 8- or 16-bit image, found {img.dtype}")
    if img.ndim == 3:
        colour = img[:, :, :3]
        if not (np.array_equal(colour[:, :, 0], colour[:, :, 1]) and np.array_equal(colour[:, :, 1], colour[:, :, 2])):
            raise DataFileError(
                f"{path}: {what} must be grey (one channel, or a grey palette), found a colour "
                f"image with {img.shape[2]} channels"
            )
        img = colour[:, :, 0]
    return np.ascontiguousarray(img)


def check_shape(path: Path, array: NDArray[Any], shape: tuple[int, int], what: str) -> None:
    if tuple(array.shape[:2]) != tuple(shape):
        raise DataFileError(
            f"{path}: {what} is {array.shape[1]}x{array.shape[0]} (WxH) but the image is "
            f"{shape[1]}x{shape[0]}"
        )


def check_choice(value: Any, choices: Sequence[Any], name: str) -> None:
    if value not in choices:
        raise InputError(f"{name}: expected one of {tuple(choices)}, got {value!r}")


def check_hint_options(
    method: str,
    count: int | None,
    density: float | None,
    *,
    allowed: Sequence[str] = HINT_METHODS,
) -> None:
    check_choice(method, allowed, "hints")
    if count is not None and density is not None:
        raise InputError("give at most one of count= or density=")
    if count is not None and (not isinstance(count, (int, np.integer)) or count < 1):
        raise InputError(f"count: must be an integer >= 1, got {count!r}")
    if density is not None and not (0 < density <= 1):
        raise InputError(f"density: must lie in (0, 1], got {density!r}")
    if method == "scanlines" and (count is not None or density is not None):
        raise InputError("count= / density= apply to random hints; scan-line hints are set by lines=")


def sample_hints(
    gt: NDArray[np.float32],
    *,
    method: str,
    count: int | None,
    density: float | None,
    seed: int,
    lines: int = 64,
    intrinsics: Intrinsics | None = None,
    default_density: float = 0.05,
    where: Path | None = None,
) -> tuple[NDArray[np.float32], HintSampling]:
    """Draw hints from ground truth with one of `HINT_METHODS` (``where`` names the frame)."""
    if not np.any(gt > 0):
        raise DataFileError(
            f"{where or 'frame'}: ground truth has no valid pixel (after cropping) to sample hints from"
        )
    if method == "scanlines":
        if count is not None or density is not None:
            raise InputError("count= / density= apply to random hints; scan-line hints are set by lines=")
        return sample_scanline_hints(gt, lines=lines, intrinsics=intrinsics, seed=seed)
    try:
        if count is not None:
            return sample_random_hints(gt, count=count, seed=seed)
        return sample_random_hints(gt, density=density if density is not None else default_density, seed=seed)
    except InputError as exc:  # e.g. more hints than valid GT pixels: name the frame
        raise DataFileError(f"{where or 'frame'}: ground truth: {exc}") from None


def crop(array: NDArray[Any], left: int, top: int, width: int, height: int) -> NDArray[Any]:
    return np.ascontiguousarray(array[top : top + height, left : left + width])


@attrs.frozen
class FrameLoader:
    """One frame of a dataset, not read yet: ``loader.name``, and ``loader.load()`` reads it.

    [`vpp4dc.evaluation.runner.evaluate`][vpp4dc.evaluation.runner.evaluate] takes these (see [`FrameDataset.loaders`][vpp4dc.datasets.base.FrameDataset.loaders]) so a
    frame whose files are missing or corrupt is recorded as failed while the run goes on.
    """

    name: str
    dataset: FrameDataset = attrs.field(repr=False)

    def load(self) -> DatasetSample:
        """Read the frame (raises the reader's MissingFileError / DataFileError)."""
        return self.dataset.load(self.name)


@attrs.define
class FrameDataset:
    """Base of the readers: a sequence of named frames, read lazily one [`DatasetSample`][vpp4dc.datasets.sample.DatasetSample] at a time.

    ``len(ds)``, ``ds.names()``, ``iter(ds)``, ``ds[i]`` / ``ds["name"]`` and ``ds.load(name)``.
    """

    root: Path = attrs.field(converter=as_path)
    _frames: dict[str, Path] = attrs.field(factory=dict, init=False, repr=False)

    kind: ClassVar[str] = ""

    def __attrs_post_init__(self) -> None:
        self._check_options()
        self._frames = dict(self._discover())

    # -- to implement
    def _check_options(self) -> None:
        """Validate the options (InputError)."""

    def _discover(self) -> list[tuple[str, Path]]:  # pragma: no cover - abstract
        raise NotImplementedError

    def _load(self, name: str, path: Path) -> DatasetSample:  # pragma: no cover - abstract
        raise NotImplementedError

    def _sample_hints(
        self, gt: NDArray[np.float32], intrinsics: Intrinsics | None, where: Path, default_density: float
    ) -> tuple[NDArray[np.float32], HintSampling]:
        """[`sample_hints`][vpp4dc.datasets.base.sample_hints] with this reader's ``hints``, ``count``, ``density``, ``seed``, ``lines``."""
        return sample_hints(
            gt,
            method=self.hints,  # type: ignore[attr-defined]
            count=self.count,  # type: ignore[attr-defined]
            density=self.density,  # type: ignore[attr-defined]
            seed=self.seed,  # type: ignore[attr-defined]
            lines=self.lines,  # type: ignore[attr-defined]
            intrinsics=intrinsics,
            default_density=default_density,
            where=where,
        )

    # -- public
    def identity(self) -> dict[str, Any]:
        """What determines this reader's frames: ``{"kind", "root" (absolute), "options"}``, the
        options being every reader attribute (hint sampling, seed, crop, ...) as JSON values.
        [`vpp4dc.evaluation.runner.evaluate`][vpp4dc.evaluation.runner.evaluate] stores it with each record and reuses a
        record only when it is equal."""
        options = {a.name: getattr(self, a.name) for a in attrs.fields(type(self)) if a.init and a.name != "root"}
        return json.loads(json.dumps({"kind": self.kind, "root": str(self.root.resolve()), "options": options},
                                     sort_keys=True, default=repr))

    def names(self) -> list[str]:
        """The frame names, in reading order."""
        return list(self._frames)

    def load(self, name: str) -> DatasetSample:
        """Read one frame by name."""
        if name not in self._frames:
            shown = ", ".join(list(self._frames)[:8])
            more = ", ..." if len(self._frames) > 8 else ""
            raise InputError(f"{self.root}: no frame named {name!r}; frames are {shown}{more}")
        return self._load(name, self._frames[name])

    def loaders(self, limit: int | None = None) -> list[FrameLoader]:
        """One [`FrameLoader`][vpp4dc.datasets.base.FrameLoader] per frame (the first ``limit`` ones, ``limit`` >= 1), in reading order.

        Raises:
            InputError: ``limit`` is not an integer >= 1 (0 or a negative number would run nothing).
        """
        if limit is not None and (isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit < 1):
            raise InputError(f"limit: the number of frames to run must be an integer >= 1, got {limit!r}")
        names = self.names() if limit is None else self.names()[: int(limit)]
        return [FrameLoader(name, self) for name in names]

    def __len__(self) -> int:
        return len(self._frames)

    def __iter__(self) -> Iterator[DatasetSample]:
        for name, path in list(self._frames.items()):
            yield self._load(name, path)

    def __getitem__(self, key: int | str) -> DatasetSample:
        if isinstance(key, str):
            return self.load(key)
        names = self.names()
        try:
            name = names[key]
        except IndexError:
            raise IndexError(f"frame index {key} out of range for {len(names)} frame(s)") from None
        return self.load(name)


def open_reader(readers: dict[str, type], kinds: tuple[str, ...] | list[str], kind: str,
                path: str | os.PathLike[str], options: dict[str, object]) -> object:
    """``readers[kind](Path(path), **options)``, with errors naming an unknown ``kind`` or option."""
    if kind not in readers:
        raise InputError(f"kind: expected one of {kinds}, got {kind!r}")
    cls = readers[kind]
    accepted = [a.name for a in attrs.fields(cls) if a.init and a.name != "root"]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise InputError(f"{kind}: unknown option(s) {unknown}; the reader takes {accepted}")
    return cls(Path(os.fspath(path)), **options)
