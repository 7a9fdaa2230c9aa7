"""Point clouds (issue 20): ``write_ply`` / ``complete --ply`` and PLY files as ``--points``."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from vpp4dc.cli import main
from vpp4dc.errors import DataFileError, InputError
from vpp4dc.geometry.camera import Extrinsics, Intrinsics
from vpp4dc.geometry.conversions import project_points
from vpp4dc.pointcloud import depth_to_points, ply_bytes, read_ply, write_ply

K = Intrinsics(fx=40.0, fy=42.0, cx=11.5, cy=7.0)


def _scene(h: int = 16, w: int = 24):
    g = np.random.default_rng(3)
    depth = g.uniform(1.0, 6.0, (h, w)).astype(np.float32)
    depth[2, 3] = np.nan
    depth[4, 5] = 0.0
    image = g.integers(0, 256, (h, w, 3), dtype=np.uint8)
    confidence = g.uniform(0, 1, (h, w)).astype(np.float32)
    return depth, image, confidence


def _parse_binary(data: bytes):
    """An independent parser of the file write_ply promises (header text + packed records)."""
    head, body = data.split(b"end_header\n", 1)
    lines = head.decode("ascii").splitlines()
    assert lines[0] == "ply" and lines[1] == "format binary_little_endian 1.0"
    n = int(next(line for line in lines if line.startswith("element vertex")).split()[2])
    props = [line.split()[1:] for line in lines if line.startswith("property")]
    fmt = "<" + "".join({"float": "f", "uchar": "B"}[t] for t, _ in props)
    assert len(body) == n * struct.calcsize(fmt)
    rows = list(struct.iter_unpack(fmt, body))
    return [name for _, name in props], np.array(rows, dtype=np.float64)


def test_write_ply_round_trips_geometry_colours_and_confidence(tmp_path):
    depth, image, confidence = _scene()
    path = tmp_path / "cloud.ply"
    n = write_ply(path, depth, K, image, confidence)
    valid = np.isfinite(depth) & (depth > 0)
    assert n == int(valid.sum())
    names, rows = _parse_binary(path.read_bytes())
    assert names == ["x", "y", "z", "red", "green", "blue", "confidence"]
    v, u = np.nonzero(valid)
    z = depth[v, u]
    np.testing.assert_allclose(rows[:, 2], z, rtol=1e-6)
    np.testing.assert_allclose(rows[:, 0], (u - K.cx) * z / K.fx, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(rows[:, 1], (v - K.cy) * z / K.fy, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(rows[:, 3:6], image[v, u])
    np.testing.assert_allclose(rows[:, 6], confidence[v, u], rtol=1e-6)
    cloud = read_ply(path)  # the project's own reader agrees
    np.testing.assert_allclose(cloud.points, rows[:, :3], rtol=1e-6)
    np.testing.assert_array_equal(cloud.colors, image[v, u])
    np.testing.assert_allclose(cloud.properties["confidence"], confidence[v, u])


def test_points_project_back_onto_their_pixels():
    depth, _, _ = _scene()
    pts, (rows, cols) = depth_to_points(depth, K)
    back = project_points(pts.astype(np.float64), K, depth.shape)
    valid = np.isfinite(depth) & (depth > 0)
    np.testing.assert_allclose(back[valid], depth[valid], rtol=1e-5)
    assert not back[~valid].any()


def test_plyfile_reads_what_write_ply_writes(tmp_path):
    plyfile = pytest.importorskip("plyfile")
    depth, image, confidence = _scene()
    write_ply(tmp_path / "c.ply", depth, K, image, confidence)
    vertex = plyfile.PlyData.read(str(tmp_path / "c.ply"))["vertex"]
    cloud = read_ply(tmp_path / "c.ply")
    np.testing.assert_allclose(np.c_[vertex["x"], vertex["y"], vertex["z"]], cloud.points)
    np.testing.assert_array_equal(np.c_[vertex["red"], vertex["green"], vertex["blue"]], cloud.colors)
    np.testing.assert_array_equal(vertex["confidence"], cloud.properties["confidence"])


def test_open3d_reads_what_write_ply_writes(tmp_path):
    o3d = pytest.importorskip("open3d")
    depth, image, _ = _scene()
    write_ply(tmp_path / "c.ply", depth, K, image)
    pcd = o3d.io.read_point_cloud(str(tmp_path / "c.ply"))
    np.testing.assert_allclose(np.asarray(pcd.points), read_ply(tmp_path / "c.ply").points, rtol=1e-6)


@pytest.mark.parametrize("fmt", ["ascii", "binary_big_endian", "binary_little_endian"])
def test_read_ply_reads_files_written_by_plyfile_with_faces_first(tmp_path, fmt):
    plyfile = pytest.importorskip("plyfile")
    pts = np.array([(0.5, -1.0, 3.0, 10, 20, 30), (1.5, 2.0, 4.25, 200, 100, 0)],
                   dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    faces = np.array([([0, 1, 1],), ([1, 0, 0, 1],)], dtype=[("vertex_indices", "O")])
    data = plyfile.PlyData([plyfile.PlyElement.describe(faces, "face"), plyfile.PlyElement.describe(pts, "vertex")],
                           text=fmt == "ascii", byte_order=">" if fmt == "binary_big_endian" else "<")
    data.write(str(tmp_path / "p.ply"))
    cloud = read_ply(tmp_path / "p.ply")
    assert cloud.format == fmt
    np.testing.assert_allclose(cloud.points, [[0.5, -1.0, 3.0], [1.5, 2.0, 4.25]])
    np.testing.assert_array_equal(cloud.colors, [[10, 20, 30], [200, 100, 0]])


def test_sensor_frame_is_the_inverse_of_the_points_transform():
    depth, _, _ = _scene()
    angle = 0.3
    R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    extr = Extrinsics(R=R, T=np.array([0.2, -0.1, 0.05]))
    cam, _ = depth_to_points(depth, K)
    sensor, _ = depth_to_points(depth, K, extrinsics=extr)
    np.testing.assert_allclose(sensor @ R.T + extr.T, cam, atol=1e-5)  # X_cam = R X_sensor + T
    back = project_points(sensor.astype(np.float64), K, depth.shape, extr)
    valid = np.isfinite(depth) & (depth > 0)
    np.testing.assert_allclose(back[valid], depth[valid], rtol=1e-5)


def test_stride_and_min_confidence_select_vertices():
    depth, image, confidence = _scene()
    _, n_all = ply_bytes(depth, K, image, confidence)
    _, n_stride = ply_bytes(depth, K, image, confidence, stride=2)
    _, n_conf = ply_bytes(depth, K, image, confidence, min_confidence=0.5)
    valid = np.isfinite(depth) & (depth > 0)
    assert n_stride == int(valid[::2, ::2].sum())
    assert n_conf == int((valid & (confidence >= 0.5)).sum()) < n_all


@pytest.mark.parametrize("kwargs, message", [
    ({"stride": 0}, "stride"),
    ({"stride": 1.5}, "stride"),
    ({"min_confidence": 0.5}, "needs a confidence"),
    ({"confidence": np.full((16, 24), 2.0)}, "outside [0, 1]"),
    ({"confidence": np.zeros((3, 3))}, "shape"),
    ({"image": np.zeros((4, 4, 3), np.uint8)}, "image"),
])
def test_bad_point_cloud_arguments_are_input_errors(tmp_path, kwargs, message):
    depth, _, _ = _scene()
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("]", r"\]")):
        write_ply(tmp_path / "c.ply", depth, K, **kwargs)
    assert not (tmp_path / "c.ply").exists()


@pytest.mark.parametrize("depth, message", [
    (np.full((16, 24), -1.0), "negative or infinite"),
    (np.full((16, 24), np.inf), "negative or infinite"),
    (np.zeros((16, 24)), "empty"),
    (np.ones((2, 2, 2)), r"\(H, W\)"),
])
def test_bad_depth_for_a_point_cloud(tmp_path, depth, message):
    with pytest.raises(InputError, match=message):
        write_ply(tmp_path / "c.ply", depth, K)


@pytest.mark.parametrize("content, message", [
    (b"not a ply\n", "not a PLY"),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n", "end_header"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n\x00\x00", "truncated"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
     b"1 2 3\n", "truncated"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
     b"1 2 zz\n", "numbers"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
     b"1 2 3 4\n5 6 7 8\n9 10 11 12\n", "numbers"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n", "no z"),
    (b"ply\nformat ascii 2.0\nelement vertex 0\nend_header\n", "not understood"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n1\n", "bad property"),
    (b"ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int i\nend_header\n", "no 'vertex'"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x\nend_header\n1 1\n", "twice"),
    (b"ply\nformat binary_little_endian 1.0\nelement face 1\nproperty list uchar int i\nelement vertex 1\n"
     b"property float x\nproperty float y\nproperty float z\nend_header\n\xff\x00", "truncated"),
])
def test_damaged_ply_files_are_data_file_errors(tmp_path, content, message):
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(DataFileError, match=message):
        read_ply(path)


@pytest.fixture
def frame(plane_frame):
    return plane_frame


def _complete(frame, out, *extra):
    return main(["complete", "--image", str(frame["image"]), "--sparse", str(frame["sparse"]),
                 "--intrinsics", "200,200,80,48", "--baseline", "0.2", "--matcher", "sgm",
                 "--matcher-options", '{"num_disparities": 64}', "-o", str(out), *extra])


def test_complete_ply_writes_the_completed_depth_as_a_cloud(frame, tmp_path, capsys):
    ply = tmp_path / "cloud.ply"
    assert _complete(frame, tmp_path / "out", "--ply", str(ply)) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["outputs"]["ply"] == str(ply)
    depth = np.load(tmp_path / "out" / "frame_depth.npy")
    cloud = read_ply(ply)
    pts, (rows, cols) = depth_to_points(depth, Intrinsics(200, 200, 80, 48))
    np.testing.assert_allclose(cloud.points, pts, rtol=1e-6)
    np.testing.assert_array_equal(cloud.colors, frame["rgb"][rows, cols])
    conf = cloud.properties.get("confidence")
    if conf is not None:  # the pipeline's confidence map, when it gives one
        assert np.all((conf >= 0) & (conf <= 1))
    # an existing PLY is refused without --overwrite, replaced with it
    assert _complete(frame, tmp_path / "out2", "--ply", str(ply)) == 1
    assert "exists" in capsys.readouterr().err
    assert _complete(frame, tmp_path / "out2", "--ply", str(ply), "--overwrite", "--ply-stride", "4") == 0
    assert len(read_ply(ply).points) == int((depth[::4, ::4] > 0).sum())


def test_complete_ply_refuses_to_overwrite_an_input(frame, tmp_path, capsys):
    assert _complete(frame, tmp_path / "out", "--ply", str(frame["sparse"]), "--overwrite") == 1
    assert "input" in capsys.readouterr().err
    assert _complete(frame, tmp_path / "out", "--ply-stride", "2") == 1
    assert "--ply" in capsys.readouterr().err


def test_points_ply_completes_a_frame_like_points_npy(frame, tmp_path, capsys):
    k = Intrinsics(200, 200, 80, 48)
    sparse = np.zeros_like(frame["depth"])
    idx = np.random.default_rng(5).choice(sparse.size, 900, replace=False)
    sparse.flat[idx] = frame["depth"].flat[idx]
    pts, _ = depth_to_points(sparse, k)
    write_ply(tmp_path / "hints.ply", sparse, k)
    np.save(tmp_path / "hints.npy", pts)
    base = ["complete", "--image", str(frame["image"]), "--intrinsics", "200,200,80,48", "--baseline", "0.2",
            "--matcher", "sgm", "--matcher-options", '{"num_disparities": 64}']
    assert main(base + ["--points", str(tmp_path / "hints.ply"), "-o", str(tmp_path / "a")]) == 0
    assert main(base + ["--points", str(tmp_path / "hints.npy"), "-o", str(tmp_path / "b")]) == 0
    a, b = np.load(tmp_path / "a" / "frame_depth.npy"), np.load(tmp_path / "b" / "frame_depth.npy")
    np.testing.assert_array_equal(a, b)
    assert json.loads(capsys.readouterr().out.split("\n}\n")[0] + "\n}")["hints"] == 900


def test_points_ply_that_is_damaged_exits_1(frame, tmp_path, capsys):
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nend_header\n")
    code = main(["complete", "--image", str(frame["image"]), "--points", str(tmp_path / "bad.ply"),
                 "--focal", "100", "--baseline", "0.2", "--matcher", "sgm", "-o", str(tmp_path / "o")])
    assert code == 1
    assert "bad.ply" in capsys.readouterr().err
    assert not (tmp_path / "o" / "frame_depth.npy").exists()


def test_ply_applies_to_a_single_image_not_a_folder_run(tmp_path, capsys):
    code = main(["complete", "--input-folder", str(tmp_path), "--ply", str(tmp_path / "c.ply"), "--matcher", "sgm",
                 "-o", str(tmp_path / "out")])
    assert code == 1
    assert "--ply" in capsys.readouterr().err
    assert not (tmp_path / "c.ply").exists()


def test_complete_ply_leaves_out_the_pixels_below_min_confidence(frame, tmp_path, capsys):
    assert _complete(frame, tmp_path / "a", "--ply", str(tmp_path / "all.ply")) == 0
    everything = read_ply(tmp_path / "all.ply")
    threshold = float(np.median(everything.properties["confidence"]))
    assert _complete(frame, tmp_path / "b", "--ply", str(tmp_path / "some.ply"), "--min-confidence",
                     str(threshold)) == 0
    some = read_ply(tmp_path / "some.ply")
    assert 0 < len(some.points) < len(everything.points)
    assert some.properties["confidence"].min() >= threshold
    assert len(some.points) == int((np.load(tmp_path / "b" / "frame_depth.npy") > 0).sum())
