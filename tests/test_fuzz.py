"""Fuzzing (hypothesis) of the projector, the geometry, the pipeline's input checks and every reader.

Property everywhere: a valid result, or one of vpp4dc's documented errors (``InputError`` for
arrays and arguments, ``DataFileError`` / ``MissingFileError`` for files), never a bare
numpy / OpenCV / zipfile exception, a crash or a hang.

Bounded in CI by the ``vpp4dc-fuzz-ci`` profile (registered in ``tests/conftest.py``);
``VPP4DC_FUZZ=long`` selects ``vpp4dc-fuzz-long`` (``benchmarks/fuzz_long.py`` runs it and
prints the number of examples).
"""

from __future__ import annotations

import io
import os
import shutil
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from vpp4dc.geometry.camera import Extrinsics, Intrinsics
from vpp4dc.errors import DataFileError, InputError, VPP4DCError
from vpp4dc.geometry.conversions import (
    depth_to_disparity,
    disparity_to_depth,
    filter_occluded_points,
    project_points,
)
from vpp4dc.geometry.hints import Hints
from vpp4dc.io import read_depth, read_image, read_pfm, write_depth, write_image, write_pfm
from vpp4dc.matching.matcher import MatcherInfo
from vpp4dc.projection.pattern import AdaptivePattern, RandomPattern, RGBPattern
from vpp4dc.completion.pipeline import Pipeline
from vpp4dc.projection.projector import VirtualPatternProjector
from vpp4dc.geometry.rig import VirtualRig

PROFILE = "vpp4dc-fuzz-" + ("long" if os.environ.get("VPP4DC_FUZZ", "").strip().lower() == "long" else "ci")
_EXAMPLES = os.environ.get("VPP4DC_FUZZ_EXAMPLES")  # benchmarks/fuzz_long.py --examples N
FUZZ = settings(
    settings.get_profile(PROFILE),
    suppress_health_check=[HealthCheck.function_scoped_fixture],
    **({"max_examples": int(_EXAMPLES)} if _EXAMPLES else {}),
)

# Values that break naive code: NaN, inf, negative, zero, subnormal, tiny, huge.
NASTY = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, -0.0, 5e-324, 1e-300, 1e-6, 1e6, 1e30, 1e300, np.finfo(np.float32).max, -1.0]),
)
REAL_DTYPES = st.sampled_from([np.float16, np.float32, np.float64, np.uint8, np.uint16, np.int32, np.int64, np.bool_])


class ConstMatcher:
    def __init__(self, max_disparity: float | None) -> None:
        self.info = MatcherInfo(name="const", max_disparity=max_disparity)

    def compute(self, left, right, *, context=None, hints=None):
        return np.full(left.shape[:2], 1.5, dtype=np.float32)


@st.composite
def hint_sets(draw, max_side: int = 24) -> Hints:
    h, w = draw(st.integers(1, max_side)), draw(st.integers(1, max_side))
    n = draw(st.integers(0, min(h * w, 40)))
    flat = draw(st.lists(st.integers(0, h * w - 1), min_size=n, max_size=n, unique=True))
    disp = draw(st.lists(st.floats(1e-3, 1e14, allow_nan=False) | st.floats(1e-3, 40.0), min_size=n, max_size=n))
    flat = np.asarray(flat, dtype=np.int64)
    return Hints(y=flat // w, x=flat % w, disparity=np.asarray(disp, dtype=np.float64), shape=(h, w))


# =========================================================================== projector


@FUZZ
@given(hints=hint_sets(), kind=st.sampled_from(["random", "rgb", "adaptive"]), ps=st.sampled_from([1, 3, 5]),
       divisor=st.sampled_from([1, 2, 8, 32]), pad=st.booleans(), splat=st.booleans(), seed=st.integers(0, 2**16))
def test_fuzz_projector(hints, kind, ps, divisor, pad, splat, seed):
    g = np.random.default_rng(seed)
    h, w = hints.shape
    image = g.uniform(0, 255, (h, w, 3)).astype(np.float32)
    pattern = {"random": RandomPattern(patch_size=ps), "rgb": RGBPattern(patch_size=ps),
               "adaptive": AdaptivePattern(patch_size=ps)}[kind]
    proj = VirtualPatternProjector(pad=pad, splat=splat)
    try:
        pair = proj.project(hints, pattern, image, np.random.default_rng(seed), divisor=divisor)
    except InputError as exc:
        assert "MAX_PAIR_PIXELS" in str(exc)  # the only refusal for valid hints: a pair too large
        return
    hp, wp = pair.padded_shape
    assert pair.left.shape == pair.right.shape == (hp, wp, pattern.channels)
    assert hp % divisor == 0 and wp % divisor == 0 and hp >= h and wp >= w
    assert pair.left.dtype == pair.right.dtype == np.float32
    for view in (pair.left, pair.right):
        assert np.isfinite(view).all() and view.min() >= 0 and view.max() <= 255
    assert ((pair.right_coverage >= 0) & (pair.right_coverage <= 1)).all()
    assert pair.crop(np.zeros((hp, wp))).shape == (h, w)
    if not pad:
        assert pair.pad_left == wp - w < divisor


# =========================================================================== pipeline inputs


@FUZZ
@given(shape=st.sampled_from([(6, 7), (6, 7, 1), (6, 8), (5, 7), (0, 7), (6,), (6, 7, 3)]),
       dtype=REAL_DTYPES, values=st.lists(NASTY, min_size=1, max_size=8), density=st.floats(0, 1),
       img_kind=st.sampled_from(["none", "u8", "u16", "grey", "rgba", "float", "f_nan", "i32", "bad_shape"]),
       max_d=st.sampled_from([None, 4.0, 1000.0]), seed=st.integers(0, 2**16))
def test_fuzz_pipeline_inputs(shape, dtype, values, density, img_kind, max_d, seed):
    g = np.random.default_rng(seed)
    with np.errstate(all="ignore"):
        raw = np.where(g.random(shape) < density, g.choice(np.asarray(values, np.float64), size=shape), 0.0)
        depth = raw.astype(dtype)
    image = {
        "none": None,
        "u8": g.integers(0, 256, (6, 7, 3), dtype=np.uint8),
        "u16": g.integers(0, 65536, (6, 7, 3)).astype(np.uint16),
        "grey": g.integers(0, 256, (6, 7), dtype=np.uint8),
        "rgba": g.integers(0, 256, (6, 7, 4), dtype=np.uint8),
        "float": g.uniform(0, 255, (6, 7, 3)),
        "f_nan": np.full((6, 7, 3), np.nan),
        "i32": np.zeros((6, 7, 3), np.int32),
        "bad_shape": np.zeros((6, 7, 2), np.uint8),
    }[img_kind]
    pipe = Pipeline(rig=VirtualRig(Intrinsics(50, 50, 3, 3), baseline=0.1), matcher=ConstMatcher(max_d),
                    pattern=RandomPattern(patch_size=3))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # no-hint / dropped-hint warnings
            out = pipe.complete(image, depth)
    except InputError:
        return
    h, w = depth.shape[:2]
    assert out.depth.shape == out.disparity.shape == out.valid.shape == (h, w)
    assert out.depth.dtype == np.float32
    if out.valid.any():
        assert np.isfinite(out.depth).all() and (out.depth > 0).all()
    assert len(out.hints) + out.dropped_hints == int((depth > 0).sum())


# =========================================================================== geometry


@FUZZ
@given(values=hnp.arrays(np.float64, hnp.array_shapes(max_dims=3, max_side=6), elements=NASTY),
       dtype=REAL_DTYPES, focal=NASTY, baseline=NASTY, out_dtype=st.sampled_from([np.float32, np.float64]))
def test_fuzz_depth_disparity_conversion(values, dtype, focal, baseline, out_dtype):
    with np.errstate(all="ignore"):
        arr = values.astype(dtype)
    for fn in (depth_to_disparity, disparity_to_depth):
        try:
            out = fn(arr, focal, baseline, dtype=out_dtype)
        except InputError:
            continue
        assert out.shape == arr.shape and out.dtype == out_dtype
        assert np.isfinite(out).all() and (out >= 0).all()  # 0 = invalid, never NaN / inf / negative
        nan_out = fn(arr, focal, baseline, dtype=out_dtype, invalid=np.nan)
        assert np.array_equal(np.isnan(nan_out), out == 0)  # NaN exactly where the default gives 0
        assert not np.isinf(nan_out).any() and (nan_out[~np.isnan(nan_out)] > 0).all()


@FUZZ
@given(points=hnp.arrays(np.float64, st.tuples(st.integers(0, 30), st.sampled_from([2, 3, 4])), elements=NASTY),
       fx=st.floats(1e-3, 1e6), cx=st.floats(-5, 40), angle=st.floats(-7, 7), t=st.floats(-1e6, 1e6),
       shape=st.tuples(st.integers(1, 20), st.integers(1, 20)))
def test_fuzz_project_points(points, fx, cx, angle, t, shape):
    c, s = np.cos(angle), np.sin(angle)
    extr = Extrinsics(R=[[c, 0, s], [0, 1, 0], [-s, 0, c]], T=[t, 0, 0])
    try:
        depth = project_points(points, Intrinsics(fx, fx, cx, cx / 2), shape, extr)
    except InputError:
        return
    assert depth.shape == shape and depth.dtype == np.float32
    assert np.isfinite(depth).all() and (depth >= 0).all()


@FUZZ
@given(depth=hnp.arrays(np.float64, hnp.array_shapes(min_dims=1, max_dims=3, max_side=12), elements=NASTY),
       window=st.integers(-2, 9), threshold=NASTY)
def test_fuzz_filter_occluded_points(depth, window, threshold):
    try:
        out = filter_occluded_points(depth, window=window, threshold=threshold)
    except InputError:
        return
    assert out.shape == depth.shape and out.dtype == np.float32
    kept = out > 0
    assert np.array_equal(out[kept], depth.astype(np.float32)[kept])  # a filter only removes points


# =========================================================================== readers


def _valid_files(g: np.random.Generator) -> dict[str, bytes]:
    """A small valid file of every format the readers take, as bytes."""
    h, w = int(g.integers(1, 12)), int(g.integers(1, 12))
    depth = np.where(g.random((h, w)) < 0.5, g.uniform(0.1, 60, (h, w)), 0.0)
    files: dict[str, bytes] = {}
    tmp = io.BytesIO()
    np.save(tmp, depth.astype(np.float32))
    files["d.npy"] = tmp.getvalue()
    tmp = io.BytesIO()
    np.savez_compressed(tmp, depth=depth.astype(np.float32))
    files["d.npz"] = tmp.getvalue()
    files["d.png"] = cv2.imencode(".png", np.rint(depth * 256).astype(np.uint16))[1].tobytes()
    files["i.png"] = cv2.imencode(".png", g.integers(0, 256, (h, w, 3), dtype=np.uint8))[1].tobytes()
    files["i.jpg"] = cv2.imencode(".jpg", g.integers(0, 256, (h, w, 3), dtype=np.uint8))[1].tobytes()
    raster = depth[::-1].astype("<f4").tobytes()
    files["d.pfm"] = f"Pf\n{w} {h}\n-1.0\n".encode() + raster
    return files


@st.composite
def damaged(draw) -> tuple[str, bytes]:
    """``(file name, bytes)``: a valid file truncated, with flipped bytes, or random bytes."""
    files = _valid_files(np.random.default_rng(draw(st.integers(0, 2**32 - 1))))
    name = draw(st.sampled_from(sorted(files)))
    data = files[name]
    how = draw(st.sampled_from(["truncate", "flip", "random", "header", "intact"]))
    if how == "truncate":
        data = data[: draw(st.integers(0, len(data)))]
    elif how == "flip":
        data = bytearray(data)
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] = draw(st.integers(0, 255))
        data = bytes(data)
    elif how == "random":
        data = draw(st.binary(max_size=300))
    elif how == "header":  # a valid header, then garbage
        data = data[:16] + draw(st.binary(max_size=200))
    return name, data


@FUZZ
@given(case=damaged(), fmt=st.sampled_from([None, "kitti", "mm", "npy", "npz", "pfm"]))
def test_fuzz_file_readers(tmp_path_factory, case, fmt):
    name, data = case
    path = tmp_path_factory.mktemp("fuzz") / name
    path.write_bytes(data)
    readers = [lambda: read_depth(path, format=fmt), lambda: read_image(path),
               lambda: read_image(path, allow_16bit=True), lambda: read_pfm(path)]
    for read in readers:
        try:
            out = read()
        except DataFileError:  # MissingFileError is one too
            continue
        assert isinstance(out, np.ndarray) and out.size > 0
        if out.dtype == np.float32 and out.ndim == 2 and read is readers[0]:
            assert np.isfinite(out).all() and (out >= 0).all()  # read_depth cleans NaN/inf/negative


@FUZZ
@given(array=hnp.arrays(REAL_DTYPES, hnp.array_shapes(min_dims=0, max_dims=4, max_side=5)),
       ext=st.sampled_from([".png", ".npy", ".npz", ".pfm", ".jpg", ".exr", ""]),
       fmt=st.sampled_from([None, "kitti", "mm", "npy", "npz", "pfm", "tiff"]))
def test_fuzz_writers_round_trip_or_refuse(tmp_path_factory, array, ext, fmt):
    folder = tmp_path_factory.mktemp("w")
    for write, read in ((lambda p: write_depth(p, array, format=fmt), lambda p: read_depth(p, format=fmt)),
                        (lambda p: write_image(p, array), read_image),
                        (lambda p: write_pfm(p, array), read_pfm)):
        path = folder / f"x{ext}"
        try:
            write(path)
        except (InputError, DataFileError):
            assert not path.exists() and not list(folder.glob(".*.tmp"))  # nothing half-written
            continue
        assert isinstance(read(path), np.ndarray)
        path.unlink()


# --------------------------------------------------------------------------- dataset readers


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> dict[str, tuple[str, Path]]:
    """One tiny valid dataset per reader: ``{name: (kind, root)}``."""
    import test_datasets as td

    base = tmp_path_factory.mktemp("datasets")
    td.make_kitti_frame(base / "kitti", "f0", velodyne=True)
    td.make_nyu_frame(base / "nyu", "f0", size=(64, 48))
    td.make_void_group(base / "void", ["a"], validity=True)
    td.make_mb2001(base / "middlebury" / "2003_teddy")
    td.make_ddad_frame(base / "ddad", "f0")
    td.make_user_folder(base / "folder")
    return {k: (k if k != "kitti" else "kitti_dc", base / k) for k in ("kitti", "nyu", "void", "middlebury", "ddad", "folder")}


@FUZZ
@given(which=st.sampled_from(["kitti", "nyu", "void", "middlebury", "ddad", "folder"]), pick=st.integers(0, 10**6),
       how=st.sampled_from(["truncate", "random", "empty", "delete", "flip"]), cut=st.floats(0, 1),
       junk=st.binary(max_size=64))
def test_fuzz_dataset_readers(datasets, tmp_path_factory, which, pick, how, cut, junk):
    from vpp4dc.datasets import open_dataset

    kind, pristine = datasets[which]
    root = tmp_path_factory.mktemp(which) / "root"
    shutil.copytree(pristine, root)
    files = sorted(p for p in root.rglob("*") if p.is_file())
    assume(files)
    victim = files[pick % len(files)]
    data = victim.read_bytes()
    if how == "truncate":
        victim.write_bytes(data[: int(len(data) * cut)])
    elif how == "random":
        victim.write_bytes(junk)
    elif how == "empty":
        victim.write_bytes(b"")
    elif how == "delete":
        victim.unlink()
    else:
        b = bytearray(data)
        if b:
            b[int((len(b) - 1) * cut)] ^= 0xFF
        victim.write_bytes(bytes(b))
    try:
        ds = open_dataset(root, kind)
        for name in ds.names():
            s = ds.load(name)
            assert s.image.dtype == np.uint8 and s.image.ndim == 3
            assert s.sparse_depth.shape == s.gt_depth.shape == s.image.shape[:2]
            assert np.isfinite(s.sparse_depth).all() and (s.sparse_depth >= 0).all()
    except (DataFileError, InputError) as exc:
        assert isinstance(exc, VPP4DCError) and str(exc)
