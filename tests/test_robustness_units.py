"""Issue 16 item 4: unit mistakes (focal in mm, baseline far off, depths in mm or µm, integer
points, inverted extrinsics) and an all-invalid output end in an error or a warning naming the
likely fix, never in an all-zero or absurd depth map with exit 0. Each test is a row of
docs/robustness.md; the last ones run the checks over the real frames in ../shared/data."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from frames import plane_hints, write_png

from vpp4dc.cli import main
from vpp4dc.completion.pipeline import Pipeline, require_depth
from vpp4dc.errors import InputError
from vpp4dc.geometry.camera import Extrinsics, Intrinsics
from vpp4dc.geometry.conversions import check_extrinsics_direction, project_points
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.geometry.units import check_depth_scale, check_focal, hint_fit, points_in_metres
from vpp4dc.matching.matcher import MatcherInfo

H, W, F, B = 48, 64, 100.0, 0.2  # hints 2..3 m: d = 20 / z = 6.7..10 px
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


class PlaneMatcher:
    """A stand-in matcher: the plane's disparity everywhere (8 px = 2.5 m); counts its calls."""

    def __init__(self, max_disparity: float = 40.0) -> None:
        self.info = MatcherInfo(name="plane", max_disparity=max_disparity)
        self.calls = 0

    def compute(self, left, right, *, context=None):
        self.calls += 1
        return np.full(left.shape[:2], 8.0, np.float32)


def pipe(baseline: float = B, focal: float = F, matcher: PlaneMatcher | None = None) -> Pipeline:
    return Pipeline(rig=VirtualRig(Intrinsics(focal, focal, W / 2, H / 2), baseline=baseline),
                    matcher=matcher or PlaneMatcher())


def frame_files(tmp_path: Path, sparse: np.ndarray | None = None) -> tuple[Path, Path]:
    image, plane = plane_hints(H, W, seed=0, count=60)
    img = write_png(tmp_path / "img.png", image[:, :, ::-1])
    sp = tmp_path / "sparse.npy"
    np.save(sp, plane if sparse is None else sparse)
    return img, sp


def complete_cli(tmp_path: Path, *args: str, sparse: np.ndarray | None = None) -> tuple[int, Path]:
    """``vpp4dc complete`` on the plane frame (or ``sparse``, metres) with ``args``: (exit code, output folder)."""
    img, sp = frame_files(tmp_path, sparse)
    out = tmp_path / "out"
    argv = ["complete", "--image", str(img), "--matcher", "sgm", "-o", str(out), *args]
    if "--points" not in args:
        argv += ["--sparse", str(sp)]
    return main(argv), out


def no_outputs(out: Path) -> bool:
    return not out.exists() or not [p for p in out.iterdir() if not p.name.startswith(".")]


# ============================================================================= focal length


@pytest.mark.parametrize("focal", ["2", "1e-300", "0.004"])
def test_focal_in_mm_or_metres_fails_complete_naming_the_pixel_formula(tmp_path, capsys, focal):
    # --focal 4 (mm typed for px) on a 1216 px KITTI frame gave MAE 16 m with exit 0; on this
    # 64 px frame 2 px is 0.03 x the width as 4 px is there (4 px here: a warning, 166 deg)
    rc, out = complete_cli(tmp_path, "--focal", focal, "--baseline", "0.2")
    err = capsys.readouterr().err
    assert rc == 1 and "--focal: fx = " in err and "beyond any pinhole camera" in err
    assert "f_px = f_mm x width_px / sensor_width_mm" in err
    assert no_outputs(out)


def test_intrinsics_file_with_focal_in_mm_is_an_error(tmp_path, capsys):
    (tmp_path / "K.txt").write_text(f"2.5 0 {W / 2}\n0 2.5 {H / 2}\n0 0 1\n")
    rc, out = complete_cli(tmp_path, "--intrinsics", str(tmp_path / "K.txt"), "--baseline", "0.2")
    assert rc == 1 and "is it in mm" in capsys.readouterr().err and no_outputs(out)


def test_focal_in_mm_through_the_api_is_an_input_error_before_the_matcher_runs():
    image, sparse = plane_hints(H, W)
    m = PlaneMatcher()
    with pytest.raises(InputError, match=r"fx = 2 px is 0.0312 x the image width 64 px"):
        pipe(focal=2.0, matcher=m).complete(image, sparse)
    assert m.calls == 0
    with pytest.raises(InputError, match=r"fx = 4 px is 0.00329 x the image width 1216 px.*e.g. 4 mm .*: 760 px"):
        Intrinsics.from_focal(4.0, 1216, 352).check_image((352, 1216))  # the reported KITTI case
    with pytest.raises(InputError, match="beyond any pinhole camera"):
        project_points(np.array([[0.0, 0.0, 2.0]]), Intrinsics(2.0, 2.0, W / 2, H / 2), (H, W))


def test_borderline_and_huge_focal_lengths_warn_or_fail_by_how_sure_the_check_is():
    with pytest.warns(RuntimeWarning, match=r"fx = 6.4 px .*field of view of 157 deg.*if it is in mm"):
        check_focal(6.4, 6.4, (H, W))  # 0.1 x W: a 157 deg pinhole image, unusual but possible
    with pytest.warns(RuntimeWarning, match=r"focal length 6400 px is 100 x the image's larger side"):
        check_focal(6400.0, 6400.0, (H, W))
    with pytest.raises(InputError, match=r"1e\+05 x the image's larger side"):
        check_focal(6.4e6, 6.4e6, (H, W))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_focal(0.3 * W, 0.3 * W, (H, W))  # wide angle (94 deg): fine
        check_focal(20 * W, 20 * W, (H, W))  # a telephoto crop: fine


# ================================================================================= baseline


def test_baseline_far_too_small_is_an_error_naming_the_baselines_that_fit(tmp_path, capsys):
    # baseline 1e-4 m: every hint's disparity below 0.01 px, an empty depth map written with exit 0
    image, sparse = plane_hints(H, W)
    z = sparse[sparse > 0]
    m = PlaneMatcher(max_disparity=40.0)
    with pytest.raises(InputError, match=r"every one of the 60 hints has a virtual disparity below 1 px") as exc:
        pipe(baseline=1e-4, matcher=m).complete(image, sparse)
    lo, hi = z.max() / F, 40.0 * z.min() / F  # every hint within 1..40 px
    assert f"a baseline of {lo:.3g}..{hi:.3g} m keeps every hint within 1..40 px" in str(exc.value)
    assert m.calls == 0
    rc, out = complete_cli(tmp_path, "--focal", str(F), "--baseline", "1e-4")
    assert rc == 1 and "a baseline of" in capsys.readouterr().err and no_outputs(out)


def test_baseline_far_too_large_drops_every_hint_api_warns_and_complete_fails(tmp_path, capsys):
    image, sparse = plane_hints(H, W)
    with pytest.warns(RuntimeWarning, match=r"60 of 60 hints .* dropped, not painted; a baseline of"):
        result = pipe(baseline=1e6).complete(image, sparse)
    assert np.isnan(result.depth).all() and result.dropped_hints == 60  # the API keeps rows 4/7
    assert any("a baseline of" in issue for issue in result.issues)
    with pytest.raises(InputError, match=r"no valid depth \(0 hints used, 60 dropped\).*a baseline of"):
        require_depth(result)
    rc, out = complete_cli(tmp_path, "--focal", str(F), "--baseline", "1e6")
    err = capsys.readouterr().err
    assert rc == 1 and "has no valid depth" in err and "a baseline of" in err and no_outputs(out)


def test_baseline_typed_in_millimetres_is_named(tmp_path, capsys):
    rc, out = complete_cli(tmp_path, "--focal", str(F), "--baseline", "200")
    err = capsys.readouterr().err
    assert rc == 1 and "200 looks like millimetres (0.2 m)" in err and no_outputs(out)


def test_most_hints_out_of_range_warns_with_the_fitting_baselines_but_completes():
    image, sparse = plane_hints(H, W, count=60)
    near = sparse.copy()
    near[sparse > 0] = np.where(np.arange(60) < 40, 0.2, sparse[sparse > 0])  # 40 hints at 0.2 m: 100 px > 40
    with pytest.warns(RuntimeWarning, match=r"40 of 60 hints .* dropped, not painted; a baseline of"):
        result = pipe().complete(image, near)
    assert result.valid.any() and result.dropped_hints == 40
    far = sparse.copy()
    far[sparse > 0] = np.where(np.arange(60) < 40, 50.0, sparse[sparse > 0])  # 0.4 px
    with pytest.warns(RuntimeWarning, match=r"67% of the 60 hints have a virtual disparity below 1 px.*a baseline of"):
        pipe().complete(image, far)


def test_no_hint_at_all_fails_complete_and_writes_nothing(tmp_path, capsys):
    rc, out = complete_cli(tmp_path, "--focal", str(F), "--baseline", "0.2", sparse=np.zeros((H, W), np.float32))
    assert rc == 1 and "no valid hint (all zero)" in capsys.readouterr().err and no_outputs(out)


def test_hint_fit_gives_the_baselines_that_keep_every_hint_in_range():
    d = np.array([2.0, 10.0, 50.0])  # b f = 100 (b = 1, f = 100): z = 50, 10, 2 m
    fit = hint_fit(d, 100.0, 1.0, 40.0)
    assert fit.above == pytest.approx(1 / 3) and fit.below == 0.0
    assert fit.baselines == pytest.approx((50 / 100, 40 * 2 / 100))  # far hint at 1 px .. near hint at 40 px
    wide = hint_fit(np.array([0.5, 400.0]), 100.0, 1.0, 40.0)  # depths span 800x > 40x
    assert wide.baselines[0] > wide.baselines[1] and "no single baseline" in wide.advice()


# ============================================================================== depth units


@pytest.mark.parametrize(("scale", "unit"), [(1e6, "micrometres"), (None, "")])
def test_hints_of_thousands_of_km_are_an_error_naming_the_unit(tmp_path, capsys, scale, unit):
    image, sparse = plane_hints(H, W)
    bad = sparse * scale if scale else np.where(sparse > 0, 1e9, 0).astype(np.float32)  # ×1e6, or 1e9 m
    with pytest.raises(InputError, match=r"median hint depth is .*no depth sensor measures that") as exc:
        pipe().complete(image, bad)
    assert unit in str(exc.value)
    rc, out = complete_cli(tmp_path, "--focal", str(F), "--baseline", "0.2", sparse=bad)
    assert rc == 1 and "no depth sensor measures that" in capsys.readouterr().err and no_outputs(out)


def test_depth_in_millimetres_warns_and_fails_complete_naming_millimetres(tmp_path, capsys):
    image, sparse = plane_hints(H, W)
    with pytest.warns(RuntimeWarning, match=r"median hint depth is 2.47e\+03 m.*look like millimetres \(median 2.47 m"):
        check_depth_scale(sparse[sparse > 0] * 1000)
    with pytest.raises(InputError, match=r"below 1 px.*check the depth unit: they look like millimetres"):
        pipe().complete(image, sparse * 1000)  # d = 0.008 px
    rc, out = complete_cli(tmp_path, "--focal", str(F), "--baseline", "0.2", sparse=sparse * 1000)
    assert rc == 1 and "look like millimetres" in capsys.readouterr().err and no_outputs(out)


# ============================================================================ integer points


def plane_points(n: int = 80) -> np.ndarray:
    """``(n, 3)`` points in metres on the plane z = 2..3 m, in front of the camera."""
    g = np.random.default_rng(1)
    u, v = g.uniform(2, W - 3, n), g.uniform(2, H - 3, n)
    z = 2.0 + u / W
    return np.stack([(u - W / 2) * z / F, (v - H / 2) * z / F, z], axis=1)


def test_integer_points_need_an_explicit_unit():
    # int32 centimetres were taken as metres (depths of 200..300 m)
    cm = np.round(plane_points() * 100).astype(np.int32)
    K = Intrinsics(F, F, W / 2, H / 2)
    with pytest.raises(InputError, match=r"integer array \(int32\) has no evident unit.*unit='m', 'cm' or 'mm'"):
        project_points(cm, K, (H, W))
    depth = project_points(cm, K, (H, W), unit="cm")
    assert np.array_equal(depth, project_points(cm / 100.0, K, (H, W)))
    assert 1.9 < depth[depth > 0].min() and depth.max() < 3.1
    assert np.array_equal(points_in_metres(np.array([[1000, 0, 2000]]), "mm"), [[1.0, 0.0, 2.0]])
    with pytest.raises(InputError, match="unit must be one of m, cm, mm"):
        points_in_metres(cm, "inch")


def test_integer_points_file_needs_points_unit_on_the_command_line(tmp_path, capsys):
    cm = np.round(plane_points() * 100).astype(np.int32)
    np.save(tmp_path / "pts.npy", cm)
    rc, out = complete_cli(tmp_path, "--points", str(tmp_path / "pts.npy"), "--focal", str(F), "--baseline", "0.2")
    assert rc == 1 and "--points-unit" in capsys.readouterr().err and no_outputs(out)
    rc, out = complete_cli(tmp_path, "--points", str(tmp_path / "pts.npy"), "--points-unit", "cm",
                              "--focal", str(F), "--baseline", "0.2")
    assert rc == 0
    depth = np.load(out / "img_depth.npy")
    assert 1.5 < np.median(depth[depth > 0]) < 3.5  # metres, not 200..300


# ======================================================================= inverted extrinsics


def lidar_extrinsics() -> Extrinsics:
    """Camera-from-LiDAR of a KITTI-like rig: LiDAR x forward, y left, z up; 0.3 m above the camera."""
    R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    return Extrinsics(R=R, T=[0.0, -0.3, -0.2])


def test_inverted_extrinsics_are_an_error_suggesting_the_inverse(tmp_path, capsys):
    T = lidar_extrinsics()
    cam = plane_points()
    lidar = (cam - T.T) @ T.R  # the same points in the LiDAR frame (a forward-looking cloud)
    K = Intrinsics(F, F, W / 2, H / 2)
    right = project_points(lidar, K, (H, W), T)
    assert (right > 0).sum() >= 70
    inverted = Extrinsics.from_matrix(np.linalg.inv(T.matrix))
    with pytest.raises(InputError, match=r"they look inverted.*pass the inverse matrix"):
        project_points(lidar, K, (H, W), inverted)
    project_points(lidar, K, (H, W), inverted, check_extrinsics=False)  # the explicit override
    np.save(tmp_path / "pts.npy", lidar)
    np.savetxt(tmp_path / "T.txt", inverted.matrix)
    rc, out = complete_cli(tmp_path, "--points", str(tmp_path / "pts.npy"), "--extrinsics", str(tmp_path / "T.txt"),
                              "--focal", str(F), "--baseline", "0.2")
    assert rc == 1 and "look inverted" in capsys.readouterr().err and no_outputs(out)


def test_a_360_degree_sweep_with_the_right_extrinsics_passes_the_inversion_check():
    # about half of a 360 deg sweep is behind the camera: that is no sign of inverted extrinsics
    g = np.random.default_rng(2)
    n = 20000
    az, r = g.uniform(-np.pi, np.pi, n), g.uniform(3, 40, n)
    lidar = np.stack([r * np.cos(az), r * np.sin(az), g.uniform(-1.7, 0.5, n)], axis=1)  # x forward, z up
    K = Intrinsics(F, F, W / 2, H / 2)
    T = lidar_extrinsics()
    check_extrinsics_direction(lidar, K, (H, W), T)
    depth = project_points(lidar, K, (H, W), T)
    assert (depth > 0).any() and ((lidar @ T.R.T + T.T)[:, 2] <= 0).mean() > 0.45


# ================================================================================ real frames


def real_frames():
    from vpp4dc.datasets import open_dataset

    for kind, options in (("kitti_dc", {}), ("kitti_dc", {"crop": "paper"}), ("nyu", {}), ("ddad", {}),
                          ("middlebury", {})):
        folder = {"kitti_dc": "kitti_dc", "nyu": "nyu_v2", "ddad": "ddad_like", "middlebury": "middlebury"}[kind]
        dataset = open_dataset(SHARED / folder, kind, **options)
        for loader in dataset.loaders(len(dataset)):
            yield f"{kind}{options or ''}/{loader.name}", loader.load()


@pytest.mark.skipif(not SHARED.exists(), reason="needs ../shared/data (not present here)")
def test_real_frames_pass_every_unit_check():
    # measured: f/W 0.58 (KITTI) .. 1.12 (DDAD), hint depths 0.67..191 m, disparities 3.1..127 px
    seen = 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name, s in real_frames():
            h, w = s.sparse_depth.shape
            s.intrinsics.check_image((h, w), name)
            z = s.sparse_depth[s.sparse_depth > 0]
            check_depth_scale(z, name)
            rig = VirtualRig(s.intrinsics, baseline=s.baseline)
            fit = hint_fit(rig.depth_to_disparity(z, dtype=np.float64), rig.focal, rig.baseline, 191.0)
            assert fit.below == 0.0 and fit.above == 0.0, (name, fit)
            seen += 1
        check_focal(514.638, 518.858, (480, 640), "VOID")  # calibration only
    assert seen >= 10


@pytest.mark.skipif(not (SHARED / "ddad_like").exists(), reason="needs ../shared/data/ddad_like (not present here)")
def test_ddad_lidar_sweep_passes_the_inversion_check_and_its_crop_fails_inverted():
    d = SHARED / "ddad_like" / "scene_01_frame0"
    K = Intrinsics.from_matrix(np.loadtxt(d / "K_CAMERA_01.txt"))
    T = Extrinsics.from_matrix(np.loadtxt(d / "T_cam_from_lidar.txt"))
    with np.load(d / "lidar_points.npz") as data:
        points = data["data"]
    shape = (1216, 1936)
    check_extrinsics_direction(points, K, shape, T)  # 360 deg: 11.8 % land with T, 9.5 % with its inverse
    depth = project_points(points, K, shape, T)
    inside = depth > 0
    assert inside.sum() > 4000
    cam = points[:, :3] @ T.R.T + T.T
    u = np.floor(K.fx * cam[:, 0] / cam[:, 2] + K.cx + 0.5)
    v = np.floor(K.fy * cam[:, 1] / cam[:, 2] + K.cy + 0.5)
    front = points[(cam[:, 2] > 0) & (u >= 0) & (u < shape[1]) & (v >= 0) & (v < shape[0])]
    with pytest.raises(InputError, match="look inverted"):  # the camera's crop of the sweep, T inverted
        check_extrinsics_direction(front, K, shape, Extrinsics.from_matrix(np.linalg.inv(T.matrix)))


def test_a_folder_frame_with_no_usable_hint_is_a_failure_not_an_all_zero_file(tmp_path, capsys):
    root = tmp_path / "data"
    for sub in ("image", "sparse"):
        (root / sub).mkdir(parents=True)
    (root / "intrinsics.txt").write_text(f"{F} 0 {W / 2}\n0 {F} {H / 2}\n0 0 1\n")
    for name, empty in (("a", False), ("b", True)):
        image, sparse = plane_hints(H, W)
        write_png(root / "image" / f"{name}.png", image)
        np.save(root / "sparse" / f"{name}.npy", np.zeros_like(sparse) if empty else sparse)
    out = tmp_path / "out"
    rc = main(["complete", "--input-folder", str(root), "--kind", "folder", "--matcher", "sgm", "--baseline", "0.2",
               "-o", str(out)])
    assert rc == 0
    assert (out / "a_depth.npy").exists() and not (out / "b_depth.npy").exists()
    assert "no valid hint (all zero)" in (out / "b_error.json").read_text()


def test_a_few_hints_beyond_100_km_are_an_error_even_with_a_plausible_median():
    # they would widen the frame's plausible depth range until any matcher output passed
    image, sparse = plane_hints(H, W)
    ys, xs = np.nonzero(sparse)
    sparse[ys[:3], xs[:3]] = 1e9
    with pytest.raises(InputError, match=r"3 of 60 hints lie farther than 100000 m \(the farthest 1e\+09 m"):
        pipe().complete(image, sparse)


def test_a_baseline_so_small_that_every_disparity_underflows_is_an_error_not_no_hints():
    image, sparse = plane_hints(H, W)
    with pytest.warns(RuntimeWarning, match="check the depth unit"), \
            pytest.raises(InputError, match=r"none of the 60 hints has a representable virtual disparity"):
        pipe(baseline=5e-324).complete(image, sparse * 1e4)  # b f / z = 5e-324 x 100 / 25000 -> 0


def test_project_points_with_raw_matrices_is_an_input_error_naming_the_argument():
    K = Intrinsics(F, F, W / 2, H / 2)
    with pytest.raises(InputError, match=r"intrinsics: expected a vpp4dc Intrinsics.*got ndarray"):
        project_points(plane_points(), K.matrix, (H, W))
    with pytest.raises(InputError, match=r"extrinsics: expected None or a vpp4dc Extrinsics.*got ndarray"):
        project_points(plane_points(), K, (H, W), np.eye(4))


def test_demo_with_a_baseline_dropping_every_hint_fails_instead_of_printing_nan(capsys):
    assert main(["demo", "--matcher", "sgm", "--baseline", "1e6"]) == 1
    captured = capsys.readouterr()
    assert "has no valid depth" in captured.err and "a baseline of" in captured.err and "nan" not in captured.out
