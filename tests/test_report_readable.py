"""report.html names the settings actually used, puts a colour bar with its range under every
depth and error picture (one range per frame), shows each method's depth, error and that
frame's metrics side by side, and marks no column where every value ties; ``complete``
previews state their colour range."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from vpp4dc.datasets import open_dataset
from vpp4dc.evaluation.report import colors_path, write_report
from vpp4dc.evaluation.runner import MethodSpec, evaluate
from vpp4dc.io import read_image, write_depth, write_image
from vpp4dc.visualize import (
    ERROR_SCALE,
    color_ramp,
    colorize_depth,
    depth_color_range,
    depth_legend,
    depth_preview,
    depth_ticks,
)

H, W = 40, 64


def write_folder(root, n: int = 2):
    """``n`` frames in the user layout (image/, gt/, one K), depth 3..8 m across each frame."""
    for i in range(n):
        g = np.random.default_rng(i)
        write_image(root / "image" / f"f{i}.png", g.integers(0, 256, (H, W, 3), dtype=np.uint8))
        gt = np.broadcast_to(3.0 + 5.0 * np.arange(W, dtype=np.float32)[None, :] / W + i, (H, W)).copy()
        write_depth(root / "gt" / f"f{i}.png", gt, format="kitti")
    (root / "intrinsics.txt").write_text(f"60 0 {W / 2}\n0 60 {H / 2}\n0 0 1\n")
    return root


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    data = write_folder(tmp / "data")
    dataset = open_dataset(data, "folder", count=40, seed=3)
    out = tmp / "eval"
    evaluate(dataset.loaders(), [MethodSpec.parse("nearest"), MethodSpec.parse("linear")], out, progress=False,
             dataset_note="FolderDataset at data (2 frames), options {\"count\": 40, \"seed\": 3}")
    return out, write_report(out).read_text()


def test_the_report_names_dataset_reader_options_and_hints_used(report):
    out, text = report
    settings = text.split("<h2>Settings</h2>", 1)[1].split("</table>", 1)[0]
    assert "folder at " in settings and str((out.parent / "data").resolve()) in settings
    assert '"count": 40' not in settings  # not a dump of the note: the reader's own options, one by one
    assert "count = 40" in settings and "seed = 3" in settings and "baseline = 0.1" in settings
    # 40 hints on 40 x 64 px (all with ground truth): 1.5625 % of the image and of the ground truth
    assert "40 per frame" in settings and "density 1.56% of the image pixels" in settings
    assert "1.56% of the valid ground-truth pixels" in settings and "random hints from the ground truth, seed 3" in settings
    assert "nearest: baseline" in settings and "linear: baseline" in settings
    assert "kitti_dc {}" not in text and "options {}" not in text


def test_every_depth_and_error_picture_has_a_colour_bar_with_the_frames_range(report):
    out, text = report
    for frame in ("f0", "f1"):
        colors = json.loads(colors_path(out / "frames" / frame).read_text())
        gt = read_depth_png(out.parent / "data" / "gt" / f"{frame}.png")
        near, far = depth_color_range(gt)  # the ground truth's 2nd..98th percentiles
        assert colors["depth"]["near_m"] == pytest.approx(near) and colors["depth"]["far_m"] == pytest.approx(far)
        assert colors["error"]["max_m"] == pytest.approx(0.05 * far) and colors["image"] == [H, W]
        section = frame_section(text, frame)
        assert f"depth {near:.3g} m (near, warm) to {far:.3g} m (far, cold)" in section  # the range, stated once
        for pic in ("hints", "gt", "nearest_depth", "nearest_error", "linear_depth", "linear_error"):
            after = section.split(f"frames/{frame}/{pic}.png", 1)[1].split("</figure>", 1)[0]
            assert "class='bar'" in after, pic  # a colour bar under the picture ...
            ticks = re.findall(r"<span[^>]*>([^<]+)</span>", after)
            ends = (f"{near:.3g} m", f"{far:.3g} m") if "error" not in pic else ("0", f"{0.05 * far:.3g} m")
            assert (ticks[0], ticks[-1]) == ends, pic  # ... labelled with that frame's range
        assert "rgb.png" in section and "class='bar'" not in section.split("rgb.png", 1)[1].split("</figure>", 1)[0]


def test_each_method_row_shows_its_depth_error_and_that_frames_metrics(report):
    out, text = report
    for frame in ("f0", "f1"):
        section = frame_section(text, frame)
        for label in ("nearest", "linear"):
            row = section.split(f"<div class='method'><h4>{label}</h4>", 1)[1].split("<div class='method'>", 1)[0]
            record = json.loads((out / "frames" / frame / f"{label}.json").read_text())
            assert f"frames/{frame}/{label}_depth.png" in row and f"frames/{frame}/{label}_error.png" in row
            assert "this frame" in row and "MAE (m)" in row
            assert f"<td>GT not hints</td><td>{record['metrics']['non_hint']['mae']:.4f}</td>" in row
            assert f"<td>all GT pixels</td><td>{record['metrics']['all']['mae']:.4f}</td><td>{record['metrics']['all']['rmse']:.4f}</td>" in row


def test_a_column_where_every_value_ties_is_not_marked(tmp_path):
    split = {"mae": 0.5, "rmse": 0.9, "imae": 10.0, "irmse": 20.0, "rel": 0.1, "coverage": 1.0}
    other = split | {"mae": 0.4, "rmse": 0.9}
    time = {"seconds": 0.01, "frames": 1.0}
    (tmp_path / "metrics.json").write_text(json.dumps({
        "a": {"all": split, "non_hint": split, "time": time}, "b": {"all": other, "non_hint": other, "time": time}}))
    text = write_report(tmp_path).read_text()
    table = text.split("all ground-truth pixels</h3>", 1)[1].split("</table>", 1)[0]
    rows = {r.split("</td>", 1)[0]: r for r in table.split("<tr><td>")[1:]}
    cells = {m: re.findall(r"<td( class=\"best\")?>([^<]*)</td>", rows[m]) for m in "ab"}  # after the label
    marked = {m: [bool(c) for c, _ in cells[m][:6]] for m in "ab"}
    # MAE differs: b is marked; RMSE, iMAE, iRMSE, REL and coverage tie: nothing marked there
    assert marked == {"a": [False] * 6, "b": [True] + [False] * 5}
    one = tmp_path / "one"
    one.mkdir()
    (one / "metrics.json").write_text(json.dumps({"a": {"all": split, "non_hint": split, "time": time}}))
    assert 'class="best"' not in write_report(one).read_text()  # a single method ties with itself


def test_depth_ticks_are_even_in_inverse_depth_and_the_ramp_matches_the_pictures():
    ticks = depth_ticks(2.0, 8.0, 3)
    assert ticks == [(0.0, pytest.approx(2.0)), (0.5, pytest.approx(3.2)), (1.0, pytest.approx(8.0))]
    depth = np.array([[2.0, 8.0]])
    rgb = colorize_depth(depth, vmin=2.0, vmax=8.0)
    ramp = color_ramp("turbo", 256)
    assert (rgb[0, 0] == ramp[-1]).all() and (rgb[0, 1] == ramp[0]).all()  # near = warm end, far = cold end
    assert tuple(color_ramp(ERROR_SCALE, 3)[0]) == (0, 255, 0) and tuple(color_ramp(ERROR_SCALE, 3)[-1]) == (255, 0, 0)


def test_complete_preview_states_its_colour_range(tmp_path):
    from vpp4dc.completion.methods import output_paths, write_outputs

    depth = np.broadcast_to(np.linspace(2.0, 30.0, 200, dtype=np.float32)[None, :], (120, 200)).copy()
    depth[:10] = 0.0  # holes stay black
    picture, legend = depth_preview(depth)
    near, far = np.percentile(depth[depth > 0], [2, 98])
    assert legend == {"cmap": "turbo", "scale": "inverse depth", "near_m": pytest.approx(near),
                      "far_m": pytest.approx(far)} == depth_legend(depth)
    assert picture.shape[0] > 120 and picture.shape[1] == 200
    assert (picture[:120] == colorize_depth(depth)).all()  # the picture itself, then the colour bar
    strip = picture[120:]
    assert (strip[1, 0] == color_ramp("turbo")[-1]).all() and (strip[1, -1] == color_ramp("turbo")[0]).all()
    paths = output_paths(tmp_path, "f")
    write_outputs(paths, depth)
    assert (read_image(paths["preview"]) == picture).all()  # complete's preview carries the bar
    assert depth_legend(np.zeros((4, 4)))["near_m"] is None


def test_single_frame_complete_summary_holds_the_preview_range(tmp_path, capsys):
    from vpp4dc.cli import main

    write_folder(tmp_path / "data", 1)
    rng = np.random.default_rng(0)
    gt = np.broadcast_to(3.0 + 5.0 * np.arange(W, dtype=np.float32)[None, :] / W, (H, W))
    sparse = np.zeros((H, W), np.float32)
    ys, xs = rng.integers(0, H, 80), rng.integers(0, W, 80)
    sparse[ys, xs] = gt[ys, xs]
    write_depth(tmp_path / "sparse.png", sparse, format="kitti")
    argv = ["complete", "--image", str(tmp_path / "data" / "image" / "f0.png"), "--sparse", str(tmp_path / "sparse.png"),
            "--focal", "60", "--method", "nearest", "-o", str(tmp_path / "out")]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    depth = np.load(tmp_path / "out" / "f0_depth.npy")
    near, far = depth_color_range(depth)
    assert summary["preview_colors"] == {"cmap": "turbo", "scale": "inverse depth",
                                         "near_m": pytest.approx(near), "far_m": pytest.approx(far)}


def frame_section(text: str, frame: str) -> str:
    return text.split(f"<div class='frame'><h3>{frame}</h3>", 1)[1].split("<div class='frame'>", 1)[0]


def read_depth_png(path):
    from vpp4dc.io import read_depth

    return read_depth(path, format="kitti")


def test_kitti_units_get_the_leaderboard_table_and_a_row_per_frame(tmp_path):
    data = write_folder(tmp_path / "data", 1)
    out = tmp_path / "eval"
    evaluate(open_dataset(data, "folder", count=40).loaders(), [MethodSpec.parse("nearest")], out, progress=False,
             units="kitti")
    text = write_report(out).read_text()
    record = json.loads((out / "frames" / "f0" / "nearest.json").read_text())["metrics"]["kitti"]
    assert "KITTI leaderboard</h3>" in text and "<th>MAE (mm)</th>" in text
    # the frame's row: MAE, RMSE (mm), iMAE, iRMSE (1/km), no REL, coverage, under the same columns
    row = (f"<td>KITTI (mm, 1/km)</td><td>{record['mae']:.4f}</td><td>{record['rmse']:.4f}</td>"
           f"<td>{record['imae']:.4f}</td><td>{record['irmse']:.4f}</td><td>–</td>")
    assert row in frame_section(text, "f0")


def test_report_of_a_folder_that_is_no_evaluation_names_the_problem(tmp_path):
    from vpp4dc.errors import MissingFileError

    with pytest.raises(MissingFileError, match=r"metrics\.json: missing or unreadable; is .* an evaluation folder"):
        write_report(tmp_path)
    (tmp_path / "metrics.json").write_text("{not json")
    with pytest.raises(MissingFileError, match="missing or unreadable"):
        write_report(tmp_path)


@pytest.mark.parametrize("call", [
    lambda: depth_ticks(5.0, 2.0), lambda: depth_ticks(0.0, 2.0), lambda: depth_ticks(1.0, float("nan")),
    lambda: depth_ticks(1.0, 2.0, 1), lambda: color_ramp("nope"), lambda: color_ramp("turbo", 1),
    lambda: color_ramp("turbo", True), lambda: depth_preview(np.zeros((2, 2, 2))), lambda: depth_legend("x"),
])
def test_colour_bar_helpers_refuse_bad_arguments(call):
    from vpp4dc.errors import InputError

    with pytest.raises(InputError):
        call()


def test_a_damaged_colour_file_or_record_leaves_that_part_out(tmp_path):
    data = write_folder(tmp_path / "data", 2)
    out = tmp_path / "eval"
    evaluate(open_dataset(data, "folder", count=40).loaders(), [MethodSpec.parse("nearest")], out, progress=False)
    colors_path(out / "frames" / "f0").write_text("{broken")
    (out / "frames" / "f0" / "nearest.json").write_text("[1, 2]")
    text = write_report(out).read_text()
    f0, f1 = frame_section(text, "f0"), frame_section(text, "f1")
    assert "class='bar'" not in f0 and "Colour ranges" not in f0 and "no record" in f0
    assert "class='bar'" in f1 and "this frame" in f1
