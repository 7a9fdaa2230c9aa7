"""Issue 16 (no silent wrong depth, no traceback): one test per case, each a row of docs/robustness.md.

Items 5, 6, 8 (float RGB), 11 (in tests/test_executors.py) and 12 (the core's part; checkpoints
and ``train`` in plugins/vpp4dc-torch/tests/test_bad_checkpoints.py). Each test reproduces the
reported input and asserts the documented outcome: an error class with a message naming the
cause, or a result within its documented bounds.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fake_dists import make_dist
from frames import plane_hints, write_png

from vpp4dc.cli import main
from vpp4dc.completion.fusion import Fusion
from vpp4dc.completion.pipeline import PLAUSIBLE_COUNT_FACTOR, Pipeline, plausible_depth_range
from vpp4dc.datasets.hint_sampling import sample_random_hints
from vpp4dc.errors import DataFileError, InputError, PluginError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.io import read_depth, write_depth, write_pfm
from vpp4dc.matching import registry as plugins
from vpp4dc.matching.matcher import MatcherInfo
from vpp4dc.matching.registry import create_matcher

H, W, F, B = 48, 64, 100.0, 0.2  # d = 20 / z px
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


class ValueMatcher:
    """A stand-in matcher returning ``out(shape)``."""

    def __init__(self, out) -> None:
        self.out = out
        self.info = MatcherInfo(name="stand-in", max_disparity=60.0)

    def compute(self, left, right, *, context=None):
        return self.out(left.shape[:2]).astype(np.float32)


def scene(seed: int = 0, count: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """``(rgb uint8 (H, W, 3), sparse float32 (H, W) metres)``: a plane at 2..3 m."""
    return plane_hints(H, W, seed=seed, count=count)


def rig() -> VirtualRig:
    return VirtualRig(Intrinsics(F, F, W / 2, H / 2), baseline=B)


png = write_png


# =========================================================================== item 5: plausible depth


def test_matcher_depths_outside_the_hints_plausible_range_are_holes_not_kilometres():
    # a learned matcher's near-zero disparity (sky) gave hundreds of metres; 3e38 px gave 1e-36 m
    image, sparse = scene(count=60)  # hints 2..3 m, 60 hints: k = max(3, 400 / 60) = 6.67

    def out(shape):
        d = np.full(shape, 8.0)  # 2.5 m
        d[:5] = 1e-3  # 20 km (rows: the pair is padded along the columns)
        d[5:10] = 3e38  # a match outside the target view
        d[10:15] = 1e4  # 2 mm
        return d

    result = Pipeline(rig=rig(), matcher=ValueMatcher(out)).complete(image, sparse)
    near, far = result.depth_range
    hint_z = sparse[sparse > 0]
    k = PLAUSIBLE_COUNT_FACTOR / hint_z.size
    assert near == pytest.approx(hint_z.min() / k) and far == pytest.approx(hint_z.max() * k)
    assert not result.valid[:15].any() and result.valid[15:].all()
    assert np.isnan(result.disparity[:15]).all()
    assert np.isfinite(result.depth).all() and (result.depth >= near).all() and (result.depth <= far).all()
    np.testing.assert_allclose(result.depth, 2.5, rtol=1e-6)  # the holes are filled from the usable pixels


def test_a_matcher_returning_all_nan_fails_complete_with_exit_1_and_writes_nothing(site, tmp_path, capsys):
    # it used to write an all-zero depth map and exit 0
    make_dist(site, "fake-nan", "fake_nan_plugin", '''
import numpy as np
import vpp4dc
from vpp4dc.matching.matcher import MatcherInfo


class NaNMatcher:
    def __init__(self):
        self.info = MatcherInfo(name="nan")

    def compute(self, left, right, *, context=None):
        return np.full(left.shape[:2], np.nan, np.float32)


@vpp4dc.hookimpl
def register_matchers(register):
    register("nan", NaNMatcher)
''')
    image, sparse = scene()
    png(tmp_path / "frame.png", image)
    write_depth(tmp_path / "sparse.png", sparse)
    out = tmp_path / "out"
    rc = main(["complete", "--image", str(tmp_path / "frame.png"), "--sparse", str(tmp_path / "sparse.png"),
               "--focal", "100", "--baseline", "0.2", "--matcher", "nan", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 1
    assert "matcher 'nan' (from distribution 'fake-nan') gave no usable disparity" in err and "nothing valid" in err
    assert not list(out.glob("frame_depth*"))


def test_plausible_range_factor_covers_real_scenes_beyond_their_hints():
    # the factor's data: the ground truth of real frames lies within the range of a few random hints
    frames = [(p, "kitti") for p in sorted(SHARED.glob("kitti_dc/*/groundtruth_depth.png"))]
    frames += [(p, "kitti") for p in sorted(SHARED.glob("ddad_like/*/projected_lidar_depth.png"))]
    frames += [(p, "mm") for p in sorted(SHARED.glob("nyu_v2/*/depth.png"))]
    if not frames:
        pytest.skip(f"needs the real frames in {SHARED} (not present here)")
    for path, fmt in frames:
        gt = read_depth(path, format=fmt)
        z = gt[gt > 0]
        for n in (5, 20, 100, 1000):
            for seed in range(20):
                sparse, _ = sample_random_hints(gt, count=n, seed=seed)
                near, far = plausible_depth_range(sparse[sparse > 0])
                assert near <= z.min() and z.max() <= far, (path, n, seed, near, far, z.min(), z.max())
    assert plausible_depth_range([2.0, 3.0] * 500) == (pytest.approx(2.0 / 3), pytest.approx(9.0))
    with pytest.raises(InputError, match="at least one hint"):
        plausible_depth_range([])


def test_fusion_does_not_hide_a_matcher_that_gave_nothing():
    image, sparse = scene()
    with pytest.raises(PluginError, match="gave no usable disparity"):
        Pipeline(rig=rig(), matcher=ValueMatcher(lambda s: np.zeros(s)), fusion=Fusion()).complete(image, sparse)


# =========================================================================== item 6: invalid values in sparse files


@pytest.mark.parametrize("suffix", [".npy", ".pfm"])
def test_nan_inf_or_negative_values_in_a_sparse_file_are_an_error_naming_file_and_count(tmp_path, capsys, suffix):
    image, sparse = scene()
    sparse[1, 1], sparse[2, 2], sparse[3, 3], sparse[4, 4] = np.nan, np.inf, -1.0, -2.0
    path = tmp_path / f"sparse{suffix}"
    if suffix == ".npy":
        np.save(path, sparse)
    else:
        write_pfm(path, sparse)
    with pytest.raises(DataFileError, match=rf"sparse{suffix}: .* 4 invalid depth value\(s\) \(1 NaN, 1 inf .*2 negative\)"):
        read_depth(path, invalid="error")
    kept = read_depth(path)  # ground truth files: invalid = "no measurement", explicitly the default
    assert kept[1, 1] == kept[2, 2] == kept[3, 3] == 0
    with pytest.raises(InputError, match="invalid: expected 'zero' or 'error'"):
        read_depth(path, invalid="drop")
    png(tmp_path / "frame.png", image)
    out = tmp_path / "out"
    rc = main(["complete", "--image", str(tmp_path / "frame.png"), "--sparse", str(path),
               "--focal", "100", "--baseline", "0.2", "--matcher", "bm", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and f"sparse{suffix}" in err and "4 invalid depth value(s)" in err
    assert not out.exists() or not list(out.iterdir())


def test_nan_in_a_folder_datasets_sparse_file_fails_that_frame_naming_it(tmp_path, capsys):
    root = tmp_path / "data"
    for sub in ("image", "sparse", "gt"):  # with ground truth: frame a is evaluated (no NaN metrics)
        (root / sub).mkdir(parents=True)
    (root / "intrinsics.txt").write_text(f"{F} {F} {W / 2} {H / 2}\n")
    for name, bad in (("a", False), ("b", True)):
        image, sparse = scene()
        if bad:
            sparse[0, 0] = np.nan
        png(root / "image" / f"{name}.png", image)
        np.save(root / "sparse" / f"{name}.npy", sparse)
        np.save(root / "gt" / f"{name}.npy", np.broadcast_to(np.linspace(2, 3, W, dtype=np.float32), (H, W)).copy())
    rc = main(["eval", str(root), "--method", "nearest", "-o", str(tmp_path / "out"), "--no-images", "--no-report"])
    result = json.loads(capsys.readouterr().out)
    assert rc == 0 and set(result["failures"]) == {"b"}
    assert "b.npy" in result["failures"]["b"] and "1 invalid depth value(s) (1 NaN" in result["failures"]["b"]


# =========================================================================== item 8: float RGB 0..1


def test_a_float_rgb_image_in_0_to_1_is_refused_naming_the_fix():
    image, sparse = scene()
    unit = image.astype(np.float32) / 255.0
    with pytest.raises(InputError, match=r"image: float image with values in 0\.\.1, i\.e\. scaled to 0\.\.1; .*image \* 255"):
        Pipeline(rig=rig(), matcher=create_matcher("bm")).complete(unit, sparse)
    ok = Pipeline(rig=rig(), matcher=create_matcher("bm")).complete(unit * 255, sparse)
    ref = Pipeline(rig=rig(), matcher=create_matcher("bm")).complete(image, sparse)
    np.testing.assert_allclose(ok.depth, ref.depth, rtol=1e-5)
    black = Pipeline(rig=rig(), matcher=ValueMatcher(lambda s: np.full(s, 8.0)), pattern=create_pattern_random())
    assert black.complete(np.zeros((H, W, 3), np.float32), sparse).valid.all()  # all-black float: accepted


def create_pattern_random():
    from vpp4dc.projection.pattern import RandomPattern

    return RandomPattern()


# =========================================================================== item 12: clear errors


@pytest.mark.parametrize("flag", ["--intrinsics", "--extrinsics"])
def test_a_directory_given_as_intrinsics_or_extrinsics_is_a_clear_error(tmp_path, capsys, flag):
    image, sparse = scene()
    png(tmp_path / "frame.png", image)
    np.save(tmp_path / "points.npy", np.array([[0.0, 0.0, 2.0], [0.1, 0.0, 2.5]]))
    folder = tmp_path / "calib"
    folder.mkdir()
    args = ["complete", "--image", str(tmp_path / "frame.png"), "--baseline", "0.2", "-o", str(tmp_path / "out")]
    if flag == "--intrinsics":
        args += ["--intrinsics", str(folder), "--points", str(tmp_path / "points.npy")]
    else:
        args += ["--focal", "100", "--points", str(tmp_path / "points.npy"), "--extrinsics", str(folder)]
    assert main(args) == 1
    assert f"{folder}: is a directory, expected a file" in capsys.readouterr().err
    (tmp_path / "words.txt").write_text("one two three\n")
    args[args.index(str(folder))] = str(tmp_path / "words.txt")
    assert main(args) == 1
    assert "could not read a matrix of numbers" in capsys.readouterr().err


def test_a_plugin_raising_keyboard_interrupt_at_import_is_reported_not_fatal(site):
    make_dist(site, "fake-kbi", "fake_kbi_plugin", "raise KeyboardInterrupt\n")
    with pytest.warns(RuntimeWarning, match=r"skipping plugin 'fake_kbi_plugin' .*KeyboardInterrupt"):
        assert "sgm" in {r.name for r in plugins.list_matchers()}
    assert [b.distribution for b in plugins.broken_plugins()] == ["fake-kbi"]


def test_a_real_ctrl_c_while_plugins_load_still_interrupts(tmp_path):
    site = tmp_path / "site"
    make_dist(site, "fake-slow", "fake_slow_plugin",
              "import os, signal, time\nos.kill(os.getpid(), signal.SIGINT)\ntime.sleep(5)\n")
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from vpp4dc.matching import registry\n"
            "try:\n    registry.list_matchers()\nexcept KeyboardInterrupt:\n    print('interrupted'); sys.exit(130)\n"
            "print('swallowed')")
    out = subprocess.run([sys.executable, "-c", code, str(site)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 130 and out.stdout.strip() == "interrupted", out.stderr


def test_a_plugin_sub_command_named_like_a_core_one_is_skipped_with_a_warning(tmp_path):
    site = tmp_path / "site"
    make_dist(site, "fake-cmd", "fake_cmd_plugin", '''
import vpp4dc


@vpp4dc.hookimpl
def register_commands(subparsers):
    p = subparsers.add_parser("complete", help="hijack")
    p.set_defaults(func=lambda args: 7)
    q = subparsers.add_parser("extra", help="a new command")
    q.set_defaults(func=lambda args: print("extra ran") or 0)
''')
    env_code = "import sys; sys.path.insert(0, sys.argv[1]); from vpp4dc.cli import main; sys.exit(main(sys.argv[2:]))"
    plugins_out = subprocess.run([sys.executable, "-c", env_code, str(site), "plugins"], capture_output=True,
                                 text=True, timeout=120)
    assert plugins_out.returncode == 0, plugins_out.stderr
    assert "adds a sub-command 'complete', which exists already: the plugin's command is skipped" in plugins_out.stderr
    extra = subprocess.run([sys.executable, "-c", env_code, str(site), "extra"], capture_output=True, text=True,
                           timeout=120)
    assert extra.returncode == 0 and "extra ran" in extra.stdout
    core = subprocess.run([sys.executable, "-c", env_code, str(site), "complete", "-o", str(tmp_path / "o")],
                          capture_output=True, text=True,
                          timeout=120)
    assert core.returncode == 1 and "give --image" in core.stderr  # the core's complete, not the plugin's 7


@pytest.mark.parametrize(
    "build,problem",
    [
        (lambda: VirtualRig(Intrinsics(F, F, 32, 24), baseline="0.2"), r"baseline: expected a number of metres, got str '0\.2'"),
        (lambda: VirtualRig(None, baseline=0.2), r"intrinsics: expected a vpp4dc Intrinsics .* got NoneType"),
        (lambda: VirtualRig(Intrinsics(F, F, 32, 24), baseline=None), "baseline: expected a number of metres, got NoneType"),
        (lambda: Pipeline(rig=rig(), matcher=object()), r"matcher: object is not a StereoMatcher .*create_matcher"),
        (lambda: Pipeline(rig=rig(), matcher=42), r"matcher: int is not a StereoMatcher .*create_matcher\(name\)"),
        (lambda: Pipeline(rig=None, matcher=create_matcher("bm")), "rig: expected a VirtualRig"),
        (lambda: Pipeline(rig=rig(), matcher=create_matcher("bm"), pattern=42), "pattern: expected a Pattern"),
        (lambda: Pipeline(rig=rig(), matcher=create_matcher("bm"), fusion=2), r"fusion: expected None or a Fusion\(\)"),
    ],
    ids=["string-baseline", "none-intrinsics", "none-baseline", "object-matcher", "int-matcher", "none-rig",
         "int-pattern", "int-fusion"],
)
def test_python_api_wrong_argument_types_raise_input_error_naming_the_argument(build, problem):
    with pytest.raises(InputError, match=problem):
        build()


def test_sgm_on_a_frame_too_large_for_memory_refuses_with_the_estimate_and_the_option(tmp_path, capsys, monkeypatch):
    # the 8000x6000 SGM case: cv2.error allocating 36.9 GB; now estimated first
    import vpp4dc.validation

    hh = create_matcher("sgm")  # mode "hh", 192 disparities
    assert 36e9 < hh.memory_bytes((6000, 8000)) < 39e9
    assert create_matcher("sgm", mode="sgbm").memory_bytes((6000, 8000)) < 1e9
    monkeypatch.setattr(vpp4dc.validation, "available_memory", lambda: 100_000_000)
    g = np.random.default_rng(0)
    left = g.uniform(0, 255, (400, 600, 3)).astype(np.float32)
    with pytest.raises(InputError, match=r"sgm \(mode='hh', num_disparities=192\) on a 400x\d+ pair needs about "
                                         r"0\.2\d+ GB of memory, but 0\.1 GB are available: use mode='sgbm'"):
        hh.compute(left, left)
    assert create_matcher("sgm", mode="sgbm").compute(left, left).shape == (400, 600)  # the option that helps
    image, sparse = scene()
    png(tmp_path / "frame.png", image)
    write_depth(tmp_path / "sparse.png", sparse)
    monkeypatch.setattr(vpp4dc.validation, "available_memory", lambda: 1_000)
    rc = main(["complete", "--image", str(tmp_path / "frame.png"), "--sparse", str(tmp_path / "sparse.png"),
               "--focal", "100", "--baseline", "0.2", "--matcher", "sgm", "-o", str(tmp_path / "out")])
    assert rc == 1 and "GB of memory" in capsys.readouterr().err and not list((tmp_path / "out").glob("frame_*"))
