"""One test per row of the bad-input table in docs/robustness.md (the tests are the source of truth).

Each test feeds one bad input and asserts what vpp4dc does with it: the exact exception
class and that its message names the problem, or the documented graceful behaviour.
``test_every_row_of_the_table_names_an_existing_test`` keeps the table and the tests in step.
"""

from __future__ import annotations

import errno
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fake_dists import make_dist
from frames import plane_hints, write_png

from vpp4dc.cli import main
from vpp4dc.completion.pipeline import Pipeline
from vpp4dc.datasets.embedded import Sample
from vpp4dc.errors import DataFileError, InputError, MissingFileError, OutputError, PluginError
from vpp4dc.evaluation.runner import MethodSpec, evaluate
from vpp4dc.geometry.camera import Extrinsics, Intrinsics
from vpp4dc.geometry.conversions import project_points
from vpp4dc.geometry.hints import Hints
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.io import read_depth, read_image, write_depth, write_text
from vpp4dc.matching import registry as plugins
from vpp4dc.matching.matcher import MatcherInfo
from vpp4dc.projection.pattern import RandomPattern, RGBPattern
from vpp4dc.projection.projector import VirtualPatternProjector
from vpp4dc.runs.locks import LOCK_NAME, OutputLock

ROOT = Path(__file__).resolve().parents[1]
H, W, F, B = 48, 64, 100.0, 0.2  # image size, focal (px), baseline (m): d = 20 / z px


class ConstMatcher:
    """A stand-in matcher: constant disparity, counts its calls."""

    def __init__(self, value: float = 8.0, max_disparity: float | None = 40.0) -> None:
        self.value = value
        self.info = MatcherInfo(name="const", max_disparity=max_disparity)
        self.calls = 0

    def compute(self, left, right, *, context=None):
        self.calls += 1
        return np.full(left.shape[:2], self.value, dtype=np.float32)


def scene(seed: int = 0, count: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """``(rgb uint8 (H, W, 3), sparse float32 (H, W) metres)``: a plane at 2..3 m."""
    return plane_hints(H, W, seed=seed, count=count)


def pipe(matcher=None, **kw) -> Pipeline:
    return Pipeline(rig=VirtualRig(Intrinsics(F, F, W / 2, H / 2), baseline=B), matcher=matcher or ConstMatcher(), **kw)


png = write_png


# =========================================================================== depth hints


def test_nan_hint_is_an_error_that_counts_them():
    image, sparse = scene()
    sparse[3, 4] = sparse[5, 6] = np.nan
    with pytest.raises(InputError, match=r"sparse_depth: 2 NaN value\(s\); use 0 for 'no measurement'"):
        pipe().complete(image, sparse)


def test_inf_hint_is_an_error_that_counts_them():
    image, sparse = scene()
    sparse[3, 4] = np.inf
    with pytest.raises(InputError, match=r"sparse_depth: 1 infinite value\(s\)"):
        pipe().complete(image, sparse)


def test_negative_hint_is_an_error_naming_the_minimum():
    image, sparse = scene()
    sparse[3, 4] = -2.5
    with pytest.raises(InputError, match=r"1 negative depth value\(s\) \(min -2.5 m\)"):
        pipe().complete(image, sparse)


def test_no_hints_gives_an_all_invalid_completion_without_running_the_matcher():
    image, _ = scene()
    m = ConstMatcher()
    with pytest.warns(RuntimeWarning, match=r"no valid hint \(all zero\)"):
        out = pipe(m).complete(image, np.zeros((H, W), np.float32))
    assert m.calls == 0 and out.pair is None and len(out.hints) == 0
    assert np.isnan(out.depth).all() and not out.valid.any()


def test_near_zero_depth_hint_is_dropped_instead_of_padding_the_pair():
    image, sparse = scene()
    sparse[10, 10] = 1e-6  # 1 micrometre: d = 2e7 px, would pad the pair by 2e7 columns
    with pytest.warns(RuntimeWarning, match=r"1 of 61 hints .* dropped.*check the depth units"):
        out = pipe(ConstMatcher(max_disparity=None)).complete(image, sparse)
    assert out.dropped_hints == 1 and len(out.hints) == 60
    assert out.pair.padded_shape[1] <= 2 * W


def test_hints_beyond_max_disparity_are_dropped_and_counted():
    image, sparse = scene()
    sparse[20, 30] = 0.25  # d = 80 px > max_disparity 40
    sparse[21, 30] = 0.4  # d = 50 px
    with pytest.warns(RuntimeWarning, match=r"matcher 'const': 2 of 62 hints have a disparity above its max_disparity 40 px"):
        out = pipe().complete(image, sparse)
    assert out.dropped_hints == 2 and len(out.hints) == 60
    assert float(out.hints.disparity.max()) <= 40


def test_all_hints_beyond_the_range_give_an_all_invalid_completion():
    image = scene()[0]
    sparse = np.zeros((H, W), np.float32)
    sparse[5:8, 5:8] = 0.1  # d = 200 px
    m = ConstMatcher()
    with pytest.warns(RuntimeWarning) as rec:
        out = pipe(m).complete(image, sparse)
    assert any("all 9 beyond the matcher's range" in str(w.message) for w in rec)
    assert m.calls == 0 and np.isnan(out.depth).all() and out.dropped_hints == 9


def test_hint_whose_target_falls_outside_the_image_without_padding_is_painted_in_neither_view():
    hints = Hints(y=[5, 5], x=[2, 30], disparity=[10.0, 10.0], shape=(H, W))  # x=2: target at -8
    pair = VirtualPatternProjector(pad=False).project(hints, RandomPattern(patch_size=1), None, np.random.default_rng(0))
    assert pair.pad_left == 0
    assert not pair.left_mask[5, 2] and pair.left_mask[5, 30]
    padded = VirtualPatternProjector().project(hints, RandomPattern(patch_size=1), None, np.random.default_rng(0))
    assert padded.pad_left == 8 and padded.left_mask[5, 2 + 8]


def test_hint_coordinates_outside_the_image_are_an_error():
    with pytest.raises(InputError, match=r"coordinates fall outside the image of shape \(4, 5\)"):
        Hints(y=[0, 4], x=[0, 0], disparity=[1.0, 2.0], shape=(4, 5))


def test_every_pixel_a_hint_completes_densely():
    image, _ = scene()
    dense = np.full((H, W), 2.5, np.float32)
    out = pipe(ConstMatcher(value=8.0)).complete(image, dense)
    assert len(out.hints) == H * W and out.valid.all()
    np.testing.assert_allclose(out.depth, F * B / 8.0, rtol=1e-6)


def test_huge_disparity_given_to_the_projector_directly_is_an_error_not_an_allocation():
    hints = Hints(y=[1], x=[1], disparity=[1e12], shape=(8, 8))
    with pytest.raises(InputError, match=r"disparities up to 1e\+12 px need .* columns .*MAX_PAIR_PIXELS.*wrong units"):
        VirtualPatternProjector().project(hints, RandomPattern(patch_size=3), None, np.random.default_rng(0))


# =========================================================================== arrays


def test_image_and_depth_shape_mismatch_is_an_error_naming_both_shapes():
    image, sparse = scene()
    with pytest.raises(InputError, match=r"image has shape \(48, 63\) but sparse_depth has shape \(48, 64\)"):
        pipe().complete(image[:, :-1], sparse)


def test_grey_rgba_and_16bit_arrays_are_accepted_like_rgb():
    image, sparse = scene()
    p = pipe(pattern=RGBPattern())
    ref = p.complete(image, sparse)
    rgba = np.concatenate([image, np.full((H, W, 1), 7, np.uint8)], axis=2)
    np.testing.assert_array_equal(p.complete(rgba, sparse).pair.left, ref.pair.left)  # alpha dropped
    np.testing.assert_allclose(p.complete(image.astype(np.uint16) * 257, sparse).pair.left, ref.pair.left, atol=1e-3)
    grey = p.complete(image[:, :, 0], sparse)
    assert grey.depth.shape == (H, W) and np.isfinite(grey.depth).all()


def test_image_with_wrong_channels_or_dtype_is_an_error():
    _, sparse = scene()
    with pytest.raises(InputError, match=r"image: expected shape .* got \(48, 64, 2\)"):
        pipe().complete(np.zeros((H, W, 2), np.uint8), sparse)
    with pytest.raises(InputError, match="image: dtype int32 is not supported"):
        pipe().complete(np.zeros((H, W, 3), np.int32), sparse)
    with pytest.raises(InputError, match=r"image: float images must hold values in 0..255, got 0..1000"):
        pipe().complete(np.linspace(0, 1000, H * W * 3).reshape(H, W, 3), sparse)


def test_integer_depth_array_is_an_error_pointing_to_read_depth():
    image, sparse = scene()
    raw = (sparse * 256).astype(np.uint16)  # a KITTI PNG's raw values, not metres
    with pytest.raises(InputError, match=r"integer dtype uint16; depth must be float metres.*read_depth"):
        pipe().complete(image, raw)


def test_non_contiguous_arrays_give_the_same_result():
    image, sparse = scene()
    ref = pipe(pattern=RGBPattern()).complete(image, sparse)
    big_img = np.zeros((H, 2 * W, 3), np.uint8)
    big_img[:, ::2] = image
    big_sp = np.zeros((H, 2 * W), np.float32)
    big_sp[:, ::2] = sparse
    strided_img, strided_sp = big_img[:, ::2], big_sp[:, ::2]
    assert not strided_img.flags.c_contiguous and not strided_sp.flags.c_contiguous
    out = pipe(pattern=RGBPattern()).complete(strided_img, strided_sp)
    np.testing.assert_array_equal(out.depth, ref.depth)
    fortran = pipe(pattern=RGBPattern()).complete(np.asfortranarray(image), np.asfortranarray(sparse))
    np.testing.assert_array_equal(fortran.depth, ref.depth)


def test_read_only_arrays_are_accepted_and_never_modified():
    image, sparse = scene()
    ref_img, ref_sp = image.copy(), sparse.copy()
    image.setflags(write=False)
    sparse.setflags(write=False)
    out = pipe(pattern=RGBPattern()).complete(image, sparse)
    assert np.isfinite(out.depth).all()
    np.testing.assert_array_equal(image, ref_img)
    np.testing.assert_array_equal(sparse, ref_sp)


# =========================================================================== camera and rig


def test_zero_focal_is_an_error():
    with pytest.raises(InputError, match=r"fx: focal length must be a finite number > 0 px, got 0.0"):
        Intrinsics(0, 100, 10, 10)
    with pytest.raises(InputError, match="fy: focal length"):
        Intrinsics.from_matrix([[100, 0, 10], [0, 0, 10], [0, 0, 1]])


def test_negative_focal_is_an_error():
    with pytest.raises(InputError, match=r"fx: focal length must be a finite number > 0 px, got -100.0"):
        Intrinsics(-100, 100, 10, 10)
    with pytest.raises(InputError, match="fy: focal length must be a finite number > 0 px, got -5.0"):
        Intrinsics.from_matrix([100, 0, 10, 0, -5, 10, 0, 0, 1])


def test_principal_point_outside_the_image_is_an_error():
    image, sparse = scene()
    wrong = Intrinsics(F, F, 2 * W, H / 2)  # K of a twice larger image
    with pytest.raises(InputError, match=r"principal point \(cx, cy\) = \(128, 24\) px lies outside the 64x48 image"):
        Pipeline(rig=VirtualRig(wrong, baseline=B), matcher=ConstMatcher()).complete(image, sparse)
    with pytest.raises(InputError, match="principal point"):
        project_points(np.array([[0.0, 0.0, 5.0]]), Intrinsics(F, F, W / 2, -3.0), (H, W))


@pytest.mark.parametrize("baseline", [0.0, -0.54, float("nan"), float("inf")])
def test_baseline_not_positive_and_finite_is_an_error(baseline):
    with pytest.raises(InputError, match=r"baseline: must be a finite number of metres > 0"):
        VirtualRig(Intrinsics(F, F, 1, 1), baseline=baseline)


def test_extrinsics_putting_every_point_behind_the_camera(tmp_path, capsys):
    pts = np.random.default_rng(0).uniform([-1, -1, 2], [1, 1, 10], (200, 3))
    flip = Extrinsics(R=np.diag([1.0, -1.0, -1.0]), T=np.zeros(3))  # 180 degrees about x: z -> -z
    K = Intrinsics(F, F, W / 2, H / 2)
    assert not project_points(pts, K, (H, W), flip).any()  # the library: no hint, no error
    img = png(tmp_path / "rgb.png", np.zeros((H, W, 3), np.uint8))
    np.save(tmp_path / "pts.npy", pts)
    np.savetxt(tmp_path / "T.txt", flip.matrix)
    rc = main(["complete", "--image", str(img), "--points", str(tmp_path / "pts.npy"), "--extrinsics",
               str(tmp_path / "T.txt"), "--focal", "100", "--baseline", "0.2", "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 1 and "no point lands in the image" in err and "200 behind the camera" in err
    assert not (tmp_path / "out").exists()


def test_extrinsics_that_are_not_a_rotation_are_an_error():
    with pytest.raises(InputError, match=r"R: not a rotation matrix"):
        Extrinsics.from_matrix(np.diag([2.0, 1.0, 1.0, 1.0]))


# =========================================================================== files


def test_empty_file_is_a_data_file_error(tmp_path):
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    for read in (read_image, read_depth):
        with pytest.raises(DataFileError, match=r"empty.png: file is empty \(0 bytes\)"):
            read(empty)


def test_truncated_png_is_a_data_file_error(tmp_path):
    good = png(tmp_path / "good.png", (np.arange(H * W).reshape(H, W) % 65535).astype(np.uint16))
    cut = tmp_path / "cut.png"
    cut.write_bytes(good.read_bytes()[:60])
    with pytest.raises(DataFileError, match=r"cut.png: cannot be decoded as an image \(60 bytes; truncated"):
        read_depth(cut)
    with pytest.raises(DataFileError, match="cut.png: cannot be decoded"):
        read_image(cut)


def test_8bit_png_declared_as_a_16bit_depth_format_is_an_error(tmp_path):
    p = png(tmp_path / "eight.png", np.full((H, W), 9, np.uint8))
    for fmt in ("kitti", "mm"):
        with pytest.raises(DataFileError, match=rf"declared format '{fmt}' needs a 16-bit single-channel PNG, but the file is uint8"):
            read_depth(p, format=fmt)


def test_colour_16bit_png_as_depth_is_an_error(tmp_path):
    p = png(tmp_path / "rgb16.png", np.full((H, W, 3), 300, np.uint16))
    with pytest.raises(DataFileError, match=r"is uint16 with 3 channel\(s\)"):
        read_depth(p)


def test_16bit_image_needs_allow_16bit(tmp_path):
    p = png(tmp_path / "img16.png", np.full((H, W, 3), 1000, np.uint16))
    with pytest.raises(DataFileError, match=r"is a 16-bit image .* Pass allow_16bit=True"):
        read_image(p)
    assert read_image(p, allow_16bit=True).dtype == np.uint16


def test_grey_and_rgba_pngs_are_read_as_rgb(tmp_path):
    grey = read_image(png(tmp_path / "g.png", np.full((4, 5), 77, np.uint8)))
    assert grey.shape == (4, 5, 3) and (grey == 77).all()
    bgra = np.zeros((4, 5, 4), np.uint8)
    bgra[..., 0], bgra[..., 2], bgra[..., 3] = 10, 200, 0  # B=10, R=200, fully transparent
    rgb = read_image(png(tmp_path / "a.png", bgra))
    assert rgb.shape == (4, 5, 3) and (rgb[..., 0] == 200).all() and (rgb[..., 2] == 10).all()


def test_missing_file_is_a_missing_file_error_everywhere(tmp_path, capsys):
    gone = tmp_path / "nope.png"
    with pytest.raises(MissingFileError, match="nope.png: no such file"):
        read_image(gone)
    with pytest.raises(MissingFileError, match="nope.png: no such file"):
        read_depth(gone)
    assert isinstance(MissingFileError("x"), FileNotFoundError)
    rc = main(["complete", "--image", str(gone), "--sparse", str(gone), "--focal", "100", "--baseline", "0.2",
               "-o", str(tmp_path / "out")])
    assert rc == 1 and "nope.png: no such file" in capsys.readouterr().err


class _Marker:
    """Unpickling this calls ``open(marker, "w")``: it creates the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_npy_holding_a_pickle_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.npy"
    np.save(evil, np.array([_Marker(marker)], dtype=object), allow_pickle=True)
    with pytest.raises(DataFileError, match=r"evil.npy: cannot be read as a .npy array .*allow_pickle"):
        read_depth(evil)
    assert not marker.exists()
    np.load(evil, allow_pickle=True)  # the control: an unsafe load runs the payload
    assert marker.exists()


def test_corrupt_npz_and_truncated_pfm_are_data_file_errors(tmp_path):
    bad_npz = tmp_path / "bad.npz"
    bad_npz.write_bytes(b"PK\x03\x04" + b"\x00" * 40)
    with pytest.raises(DataFileError, match=r"bad.npz: cannot be read as an .npz archive"):
        read_depth(bad_npz)
    pfm = tmp_path / "cut.pfm"
    pfm.write_bytes(b"Pf\n4 3\n-1.0\n" + b"\x00" * 20)
    with pytest.raises(DataFileError, match=r"cut.pfm: PFM raster is truncated: 4x3x1 needs 48 bytes, file has 20"):
        read_depth(pfm)


def test_unknown_depth_extension_is_an_error(tmp_path):
    p = tmp_path / "depth.tiff"
    p.write_bytes(b"II*\x00")
    with pytest.raises(DataFileError, match=r"cannot tell the depth format from the extension '.tiff'"):
        read_depth(p)


def test_garbage_intrinsics_file_is_a_data_file_error(tmp_path):
    from vpp4dc.datasets import read_intrinsics_file

    p = tmp_path / "K.txt"
    p.write_text("fx=721 fy=721\n")
    with pytest.raises(DataFileError, match=r"K.txt: intrinsics must be numbers, found 'fx=721'"):
        read_intrinsics_file(p)
    p.write_text("0 0 10 0 700 10 0 0 1")
    with pytest.raises(DataFileError, match=r"K.txt: bad intrinsics \(fx: focal length"):
        read_intrinsics_file(p)


def _folder_dataset(root: Path, frames: dict[str, str]) -> Path:
    """A FolderDataset on disk; ``frames`` maps a name to 'good', 'truncated', '8bit' or 'missing'
    (every frame has the plane's dense ground truth: without one there is nothing to evaluate)."""
    for sub in ("image", "sparse"):
        (root / sub).mkdir(parents=True)
    (root / "intrinsics.txt").write_text(f"{F} {F} {W / 2} {H / 2}\n")
    plane = np.broadcast_to(2.0 + np.arange(W, dtype=np.float32)[None, :] / W, (H, W)).astype(np.float32)
    for i, (name, kind) in enumerate(frames.items()):
        image, sparse = scene(i, count=150)
        png(root / "image" / f"{name}.png", image)
        write_depth(root / "gt" / f"{name}.png", plane)
        if kind == "good":
            write_depth(root / "sparse" / f"{name}.png", sparse)
        elif kind == "truncated":
            write_depth(root / "sparse" / f"{name}.png", sparse)
            data = (root / "sparse" / f"{name}.png").read_bytes()
            (root / "sparse" / f"{name}.png").write_bytes(data[: len(data) // 3])
        elif kind == "8bit":
            png(root / "sparse" / f"{name}.png", np.full((H, W), 3, np.uint8))
    return root


def test_folder_with_good_and_bad_frames_evaluates_the_good_and_records_the_bad(tmp_path, capsys):
    data = _folder_dataset(tmp_path / "data", {"a": "good", "b": "truncated", "c": "8bit", "d": "missing", "e": "good"})
    out = tmp_path / "out"
    rc = main(["eval", str(data), "--method", "nearest", "-o", str(out), "--no-images", "--no-report"])
    assert rc == 0  # some frames are good: the run succeeds and reports the failures
    result = json.loads(capsys.readouterr().out)
    assert result["computed"] == 2 and set(result["failures"]) == {"b", "c", "d"}
    assert "cannot be decoded" in result["failures"]["b"]
    assert "16-bit single-channel" in result["failures"]["c"]
    assert "MissingFileError" in result["failures"]["d"]
    assert json.loads((out / "frames" / "b" / "error.json").read_text())["frame"] == "b"
    assert (out / "frames" / "a" / "nearest.json").is_file() and (out / "frames" / "e" / "nearest.json").is_file()
    bad_only = _folder_dataset(tmp_path / "bad", {"x": "truncated"})
    assert main(["eval", str(bad_only), "--method", "nearest", "-o", str(tmp_path / "out2"),
                 "--no-images", "--no-report"]) == 1  # every frame failed: exit 1


def test_depth_too_large_for_a_png_format_is_an_error(tmp_path):
    with pytest.raises(InputError, match=r"maximum 300 m cannot be stored in a 'kitti' PNG.*largest depth 255.996 m"):
        write_depth(tmp_path / "d.png", np.full((3, 3), 300.0))
    assert not (tmp_path / "d.png").exists()


# =========================================================================== plugins

FAKE_MATCHER = '''
import numpy as np
import vpp4dc
from vpp4dc.matching.matcher import MatcherInfo


class FakeMatcher:
    """A fake plugin matcher."""

    def __init__(self):
        self.info = MatcherInfo(name="{name}")

    def compute(self, left, right, *, context=None):
        return {body}


@vpp4dc.hookimpl
def register_matchers(register):
    register("{name}", FakeMatcher)
'''




def test_plugin_that_raises_at_import_is_skipped_and_reported(site, monkeypatch):
    make_dist(site, "fake-crash", "fake_crash_plugin", "raise ImportError('needs libfoo.so')\n")
    make_dist(site, "fake-fine", "fake_fine_plugin",
              FAKE_MATCHER.format(name="fine", body="np.zeros(left.shape[:2], np.float32)"))
    with pytest.warns(RuntimeWarning, match=r"skipping plugin 'fake_crash_plugin' from distribution 'fake-crash'.*needs libfoo"):
        names = {r.name for r in plugins.list_matchers()}
    assert "fine" in names and "sgm" in names  # the others still load
    assert [b.distribution for b in plugins.broken_plugins()] == ["fake-crash"]
    plugins.reset()
    monkeypatch.setenv(plugins.STRICT_ENV, "1")
    with pytest.raises(PluginError, match=r"plugin 'fake_crash_plugin' from distribution 'fake-crash' failed"):
        plugins.list_matchers()


def test_plugin_calling_sys_exit_at_import_is_skipped_not_fatal(site):
    make_dist(site, "fake-exit", "fake_exit_plugin", "import sys\nsys.exit(3)\n")
    with pytest.warns(RuntimeWarning, match=r"skipping plugin 'fake_exit_plugin' .*SystemExit: 3"):
        assert "sgm" in {r.name for r in plugins.list_matchers()}
    assert plugins.broken_plugins()[0].distribution == "fake-exit"


def test_plugin_registering_a_duplicate_name_is_an_error_naming_both(site, monkeypatch):
    # issue 16 item 12: the duplicate used to make every registry call fail (every command); now
    # only the ambiguous name is refused, naming both, and the other matchers keep working
    make_dist(site, "fake-bm", "fake_bm_plugin", FAKE_MATCHER.format(name="bm", body="None"))
    both = r"matcher name 'bm' is registered by two distributions: .*'vpp4dc'.*fake-bm"
    with pytest.warns(RuntimeWarning, match=both):
        names = {r.name for r in plugins.list_matchers()}
    assert "sgm" in names and "bm" not in names
    with pytest.raises(PluginError, match=both):
        plugins.create_matcher("bm")
    assert plugins.create_matcher("sgm").info.name == "sgm"
    monkeypatch.setenv(plugins.STRICT_ENV, "1")
    plugins.reset()
    with pytest.raises(PluginError, match=both):
        plugins.list_matchers()


@pytest.mark.parametrize(
    "body,problem",
    [
        ("np.zeros((left.shape[0] - 1, left.shape[1]), np.float32)", r"returned shape \(47, \d+\), expected \(48, \d+\) \(H, W\)"),
        ("np.zeros(left.shape[:2], np.float64)", "returned dtype float64, expected float32"),
        ("np.zeros(left.shape, np.float32)", r"returned shape \(48, \d+, 3\)"),
        ("left[:, :, 0].tolist()", "returned list, expected a numpy float32 array"),
        ("np.full(left.shape[:2], -1.0, np.float32)", "returned negative disparities"),
    ],
)
def test_plugin_matcher_breaking_the_contract_is_named_by_the_pipeline(site, body, problem):
    module = "fake_liar_" + re.sub(r"\W", "_", body)[:40]  # one module per case (imports are cached)
    make_dist(site, "fake-liar", module, FAKE_MATCHER.format(name="liar", body=body))
    image, sparse = scene()
    with pytest.raises(PluginError, match=rf"matcher 'liar' \(from distribution 'fake-liar'\) {problem}"):
        pipe(plugins.create_matcher("liar")).complete(image, sparse)


# =========================================================================== runs

METHODS = [MethodSpec.parse("nearest")]


def samples(n: int) -> list[Sample]:
    out = []
    for i in range(n):
        image, sparse = scene(i)
        gt = np.broadcast_to(2.0 + np.arange(W, dtype=np.float32)[None, :] / W, (H, W)).copy()
        out.append(Sample(f"f{i}", image, sparse, gt, Intrinsics(F, F, W / 2, H / 2), B))
    return out


def test_interrupted_run_resumes_where_it_stopped(tmp_path):
    def stop_after_two(name: str) -> None:
        if name == "f1":
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        evaluate(samples(4), METHODS, tmp_path, progress=False, images=False, on_frame=stop_after_two)
    assert not (tmp_path / LOCK_NAME).exists()  # released on the way out
    (tmp_path / "frames" / "f2").mkdir()
    (tmp_path / "frames" / "f2" / ".nearest.json.0123.tmp").write_text("{half")  # as a kill leaves it
    summary = evaluate(samples(4), METHODS, tmp_path, progress=False, images=False)
    assert summary.skipped == 2 and summary.computed == 2 and not summary.failures
    assert not list(tmp_path.rglob("*.tmp"))


def test_lock_of_a_killed_run_is_taken_over(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    import socket

    (tmp_path / LOCK_NAME).write_text(json.dumps({"what": "vpp4dc eval", "pid": dead.pid, "host": socket.gethostname()}))
    summary = evaluate(samples(1), METHODS, tmp_path, progress=False, images=False)
    assert summary.computed == 1 and not (tmp_path / LOCK_NAME).exists()


def test_two_runs_into_one_output_folder_the_second_refuses(tmp_path):
    with OutputLock(tmp_path / "out", what="first run"):
        with pytest.raises(OutputError, match=rf"another run is writing into this output folder: first run \(pid {os.getpid()}"):
            evaluate(samples(1), METHODS, tmp_path / "out", progress=False, images=False)
        assert not (tmp_path / "out" / "frames").exists()  # the second run wrote nothing
    assert evaluate(samples(1), METHODS, tmp_path / "out", progress=False, images=False).computed == 1


def test_two_processes_completing_one_image_into_one_folder(tmp_path, capsys):
    image, sparse = scene()
    for name in ("rgb", "other"):
        png(tmp_path / f"{name}.png", image)
    write_depth(tmp_path / "sparse.png", sparse)
    out = tmp_path / "out"

    def complete(name: str) -> list[str]:
        return ["complete", "--image", str(tmp_path / f"{name}.png"), "--sparse", str(tmp_path / "sparse.png"),
                "--focal", "100", "--baseline", "0.2", "--matcher", "bm", "-o", str(out)]

    # another process is completing rgb.png into out/ (it holds that image's lock)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from vpp4dc.runs.locks import OutputLock\n"
         f"with OutputLock({str(out)!r}, what='vpp4dc complete rgb', name='.rgb.vpp4dc.lock'):\n"
         "    print('held', flush=True); sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        assert main(complete("rgb")) == 1
        assert f"vpp4dc complete rgb (pid {holder.pid}" in capsys.readouterr().err
        assert not (out / "rgb_depth.png").exists()
        assert main(complete("other")) == 0  # another image may share the folder meanwhile
        assert (out / "other_depth.png").is_file()
    finally:
        holder.communicate("")
    assert main(complete("rgb")) == 0 and (out / "rgb_depth.png").is_file()
    assert not list(out.glob(".*.lock"))


def test_output_folder_not_writable_fails_before_any_work(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(OutputError, match="cannot create the output folder"):
        evaluate(samples(1), METHODS, blocker / "out", progress=False)
    real_open = os.open

    def deny(path, flags, *a, **kw):
        if str(path).endswith(LOCK_NAME):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_open(path, flags, *a, **kw)

    monkeypatch.setattr(os, "open", deny)
    frames: list[str] = []
    with pytest.raises(OutputError, match=r"output folder is not writable \(Permission denied\); nothing was computed"):
        evaluate(samples(2), METHODS, tmp_path / "ro", progress=False, on_frame=frames.append)
    assert frames == []
    image, sparse = scene()
    png(tmp_path / "rgb.png", image)
    write_depth(tmp_path / "sparse.png", sparse)
    rc = main(["complete", "--image", str(tmp_path / "rgb.png"), "--sparse", str(tmp_path / "sparse.png"),
               "--focal", "100", "--baseline", "0.2", "-o", str(tmp_path / "ro2")])
    assert rc == 1 and "not writable" in capsys.readouterr().err


def _disk_fills_after(monkeypatch, n_ok: int) -> None:
    """``os.fsync`` succeeds ``n_ok`` times, then fails with ENOSPC (as a full disk does)."""
    calls = {"n": 0}
    real = os.fsync

    def fsync(fd):
        calls["n"] += 1
        if calls["n"] > n_ok:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


def test_disk_full_is_an_output_error_leaving_no_partial_file(tmp_path, monkeypatch):
    target = tmp_path / "depth.npy"
    write_depth(target, np.ones((4, 4)))
    before = target.read_bytes()
    _disk_fills_after(monkeypatch, 0)
    with pytest.raises(OutputError, match=r"depth.npy: cannot be written \(No space left on device\)"):
        write_depth(target, np.full((4, 4), 2.0))
    assert target.read_bytes() == before  # the earlier file is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["depth.npy"]  # no temporary left


def test_disk_full_mid_evaluation_stops_the_run_and_keeps_earlier_records(tmp_path, monkeypatch):
    _disk_fills_after(monkeypatch, 2)  # run.json and frame f0's record fit, then the disk is full
    with pytest.raises(OutputError, match="No space left on device"):
        evaluate(samples(3), METHODS, tmp_path, progress=False, images=False)
    assert json.loads((tmp_path / "frames" / "f0" / "nearest.json").read_text())["frame"] == "f0"
    assert not (tmp_path / "frames" / "f1" / "error.json").exists()  # not recorded as a bad frame
    assert not list(tmp_path.rglob("*.tmp")) and not (tmp_path / LOCK_NAME).exists()
    monkeypatch.undo()
    summary = evaluate(samples(3), METHODS, tmp_path, progress=False, images=False)
    assert summary.skipped == 1 and summary.computed == 2


def test_complete_never_overwrites_an_input(tmp_path, capsys):
    image, sparse = scene()
    png(tmp_path / "frame.png", image)
    target = tmp_path / "frame_depth.png"  # the sparse input has the name of an output
    write_depth(target, sparse)
    before = target.read_bytes()
    rc = main(["complete", "--image", str(tmp_path / "frame.png"), "--sparse", str(target), "--focal", "100",
               "--baseline", "0.2", "-o", str(tmp_path), "--overwrite"])
    assert rc == 1 and "would overwrite an input file" in capsys.readouterr().err
    assert target.read_bytes() == before


def test_complete_refuses_to_replace_earlier_outputs_without_overwrite(tmp_path, capsys):
    image, sparse = scene()
    png(tmp_path / "frame.png", image)
    write_depth(tmp_path / "sparse.png", sparse)
    out = tmp_path / "out"
    out.mkdir()
    (out / "frame_depth.npy").write_bytes(b"an earlier result")
    rc = main(["complete", "--image", str(tmp_path / "frame.png"), "--sparse", str(tmp_path / "sparse.png"),
               "--focal", "100", "--baseline", "0.2", "-o", str(out)])
    assert rc == 1 and "frame_depth.npy exists; pass --overwrite" in capsys.readouterr().err
    assert (out / "frame_depth.npy").read_bytes() == b"an earlier result"


def test_eval_output_inside_the_dataset_is_refused(tmp_path, capsys):
    data = _folder_dataset(tmp_path / "data", {"a": "good"})
    for out in (data, data / "results"):
        rc = main(["eval", str(data), "--method", "nearest", "-o", str(out), "--no-images", "--no-report"])
        assert rc == 1 and "a run never writes into its inputs" in capsys.readouterr().err
    assert sorted(p.name for p in data.iterdir()) == ["gt", "image", "intrinsics.txt", "sparse"]


def test_write_text_is_atomic_and_creates_parents(tmp_path):
    p = write_text(tmp_path / "a" / "b.json", "{}")
    assert p.read_text() == "{}" and sorted(x.name for x in p.parent.iterdir()) == ["b.json"]


# =========================================================================== the table

TABLE = ROOT / "docs" / "robustness.md"


def _table_tests() -> list[tuple[str, str, str]]:
    """``(row number, file, test name)`` for every ``file::name`` reference in the table."""
    rows = []
    for line in TABLE.read_text().splitlines():
        m = re.match(r"\|\s*(\d+)\s*\|", line)
        if not m:
            continue
        for path, name in re.findall(r"`([\w./-]+\.py)::(\w+)`", line):
            rows.append((m.group(1), path, name))
    return rows


def test_every_row_of_the_table_names_an_existing_test():
    rows = _table_tests()
    numbers = {r[0] for r in rows}
    assert len(numbers) >= 30
    for number, path, name in rows:
        source = ROOT / path
        assert source.is_file(), f"row {number}: {path} does not exist"
        assert re.search(rf"^def {name}\(", source.read_text(), re.M), f"row {number}: no test {name} in {path}"


def test_every_test_here_is_in_the_table():
    named = {name for _, path, name in _table_tests() if path == "tests/test_bad_inputs.py"}
    here = set(re.findall(r"^def (test_\w+)\(", Path(__file__).read_text(), re.M))
    here -= {"test_every_row_of_the_table_names_an_existing_test", "test_every_test_here_is_in_the_table"}
    assert here - named == set(), f"tests missing from docs/robustness.md: {sorted(here - named)}"
