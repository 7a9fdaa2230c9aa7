"""Tests for vpp4dc.io: depth/image round trips, atomic writes and every error path."""

from __future__ import annotations

import os
import struct

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from vpp4dc.errors import DataFileError, InputError, MissingFileError
from vpp4dc.io import (
    DEPTH_FORMATS,
    read_depth,
    read_image,
    read_pfm,
    write_depth,
    write_image,
    write_pfm,
)


def _sparse_depth(shape: tuple[int, int], seed: int = 0, max_m: float = 80.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.5, max_m, size=shape).astype(np.float32)
    d[rng.random(shape) < 0.4] = 0.0
    return d


def _png_bytes(array: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", array)
    assert ok
    return buf.tobytes()


# --------------------------------------------------------------------------- depth round trips


@pytest.mark.parametrize("shape", [(1, 1), (7, 13), (31, 2), (64, 48)])
def test_kitti_round_trip_quantised_to_1_256_m(tmp_path, shape):
    depth = _sparse_depth(shape, seed=sum(shape))
    path = write_depth(tmp_path / "d.png", depth)
    back = read_depth(path)
    assert back.dtype == np.float32 and back.shape == shape
    assert np.array_equal(back == 0, depth == 0)
    assert np.abs(back - depth).max() <= 0.5 / 256 + 1e-6
    # The file is a real KITTI PNG: uint16, value = round(metres * 256).
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == shape
    assert np.array_equal(raw, np.rint(depth.astype(np.float64) * 256).astype(np.uint16))


def test_kitti_exact_for_multiples_of_1_256(tmp_path):
    depth = (np.arange(1, 301, dtype=np.float32).reshape(15, 20) * 17) / 256
    back = read_depth(write_depth(tmp_path / "d.png", depth))
    assert np.array_equal(back, depth)


def test_mm_round_trip_to_1_mm(tmp_path):
    depth = _sparse_depth((9, 11), seed=3, max_m=10.0)
    path = write_depth(tmp_path / "nyu.png", depth, format="mm")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    assert np.array_equal(raw, np.rint(depth.astype(np.float64) * 1000).astype(np.uint16))
    back = read_depth(path, format="mm")
    assert np.array_equal(back == 0, depth == 0)
    assert np.abs(back - depth).max() <= 0.5e-3 + 1e-6
    # The same file read as kitti gives a different (wrong) scale: format matters.
    assert np.allclose(read_depth(path)[depth > 0] * 256 / 1000, back[depth > 0], rtol=1e-5)


@pytest.mark.parametrize("ext", ["npy", "npz", "pfm"])
@pytest.mark.parametrize("shape", [(1, 1), (5, 3), (17, 29)])
def test_float_formats_round_trip_exactly(tmp_path, ext, shape):
    depth = _sparse_depth(shape, seed=shape[0] * 31 + shape[1])
    depth[0, 0] = 123.456789  # not representable in any PNG encoding exactly
    back = read_depth(write_depth(tmp_path / f"d.{ext}", depth))
    assert back.dtype == np.float32 and back.shape == shape
    assert np.array_equal(back, depth)


@pytest.mark.parametrize("fmt", DEPTH_FORMATS)
def test_explicit_format_overrides_extension(tmp_path, fmt):
    depth = np.full((4, 6), 2.0, dtype=np.float32)
    path = write_depth(tmp_path / "weird.bin", depth, format=fmt)
    assert path == tmp_path / "weird.bin" and path.exists()  # no extension appended
    assert sorted(p.name for p in tmp_path.iterdir()) == ["weird.bin"]
    assert np.array_equal(read_depth(path, format=fmt), depth)


def test_write_depth_accepts_h_w_1_and_integer_and_float64(tmp_path):
    d3 = np.full((3, 4, 1), 5.0)
    assert np.array_equal(read_depth(write_depth(tmp_path / "a.npy", d3)), d3[:, :, 0])
    di = np.array([[0, 1], [2, 3]], dtype=np.int32)
    assert np.array_equal(read_depth(write_depth(tmp_path / "b.png", di)), di.astype(np.float32))


def test_write_depth_invalid_values_become_zero(tmp_path):
    depth = np.array([[np.nan, np.inf, -np.inf], [-3.0, 0.0, 4.5]], dtype=np.float32)
    expected = np.array([[0, 0, 0], [0, 0, 4.5]], dtype=np.float32)
    for name in ["d.png", "d.npy", "d.npz", "d.pfm"]:
        assert np.array_equal(read_depth(write_depth(tmp_path / name, depth)), expected), name
    out = tmp_path / "m.png"
    assert np.array_equal(read_depth(write_depth(out, depth, format="mm"), format="mm"), expected)


def test_kitti_tiny_valid_depth_never_becomes_zero(tmp_path):
    depth = np.array([[1e-6, 0.0, 0.001]], dtype=np.float32)
    back = read_depth(write_depth(tmp_path / "d.png", depth))
    assert back[0, 0] == pytest.approx(1 / 256) and back[0, 1] == 0 and back[0, 2] > 0
    back_mm = read_depth(write_depth(tmp_path / "m.png", depth * 0.1, format="mm"), format="mm")
    assert back_mm[0, 0] == pytest.approx(1e-3) and back_mm[0, 1] == 0


def test_kitti_largest_value_and_overflow(tmp_path):
    top = np.array([[65535 / 256]], dtype=np.float32)
    assert read_depth(write_depth(tmp_path / "ok.png", top))[0, 0] == pytest.approx(65535 / 256)
    with pytest.raises(InputError, match=r"255\.996"):
        write_depth(tmp_path / "big.png", np.array([[0.0, 300.0]], dtype=np.float32))
    assert not (tmp_path / "big.png").exists()
    with pytest.raises(InputError, match=r"65\.535"):
        write_depth(tmp_path / "big_mm.png", np.array([[70.0]]), format="mm")
    # Large depths are fine in the float formats.
    big = np.array([[1000.0]], dtype=np.float32)
    assert read_depth(write_depth(tmp_path / "big.pfm", big))[0, 0] == 1000.0


def test_read_depth_float_files_nan_inf_negative_become_zero(tmp_path):
    raw = np.array([[np.nan, 1.5], [np.inf, -2.0]], dtype=np.float32)
    np.save(tmp_path / "d.npy", raw)
    write_pfm(tmp_path / "d.pfm", raw)
    expected = np.array([[0, 1.5], [0, 0]], dtype=np.float32)
    assert np.array_equal(read_depth(tmp_path / "d.npy"), expected)
    assert np.array_equal(read_depth(tmp_path / "d.pfm"), expected)
    # read_pfm itself returns the raw values.
    pfm = read_pfm(tmp_path / "d.pfm")
    assert np.isnan(pfm[0, 0]) and np.isinf(pfm[1, 0]) and pfm[1, 1] == -2.0


def test_read_depth_npz_keys(tmp_path):
    a = np.full((2, 3), 1.0, dtype=np.float32)
    b = np.full((2, 3), 2.0, dtype=np.float32)
    np.savez(tmp_path / "named.npz", other=a, depth=b)
    assert np.array_equal(read_depth(tmp_path / "named.npz"), b)
    np.savez(tmp_path / "single.npz", whatever=a)
    assert np.array_equal(read_depth(tmp_path / "single.npz"), a)
    np.savez(tmp_path / "two.npz", x=a, y=b)
    with pytest.raises(DataFileError, match=r"two\.npz.*'depth'"):
        read_depth(tmp_path / "two.npz")


def test_read_depth_float64_npy_is_float32(tmp_path):
    np.save(tmp_path / "d.npy", np.full((3, 3, 1), 2.5))
    out = read_depth(tmp_path / "d.npy")
    assert out.dtype == np.float32 and out.shape == (3, 3) and np.all(out == 2.5)


# --------------------------------------------------------------------------- PFM


@pytest.mark.parametrize("little_endian", [True, False])
@pytest.mark.parametrize("shape", [(1, 1), (3, 5), (8, 7, 3), (2, 9, 3)])
def test_pfm_round_trip_grey_and_colour(tmp_path, shape, little_endian):
    arr = np.random.default_rng(1).normal(size=shape).astype(np.float32)
    path = write_pfm(tmp_path / "x.pfm", arr, little_endian=little_endian)
    header = path.read_bytes()[:2]
    assert header == (b"PF" if len(shape) == 3 else b"Pf")
    back = read_pfm(path)
    assert back.dtype == np.float32 and back.shape == shape
    assert np.array_equal(back, arr)


def test_pfm_layout_bottom_to_top_and_endianness(tmp_path):
    arr = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]], dtype=np.float32)
    data = write_pfm(tmp_path / "le.pfm", arr).read_bytes()
    assert data.startswith(b"Pf\n2 3\n-1.0\n")
    body = data[len(b"Pf\n2 3\n-1.0\n") :]
    assert struct.unpack("<6f", body) == (5.0, 6.0, 3.0, 4.0, 1.0, 2.0)
    data_be = write_pfm(tmp_path / "be.pfm", arr, little_endian=False).read_bytes()
    assert data_be.startswith(b"Pf\n2 3\n1.0\n")
    assert struct.unpack(">6f", data_be[len(b"Pf\n2 3\n1.0\n") :]) == (5, 6, 3, 4, 1, 2)


def test_read_pfm_hand_written_big_endian_with_odd_whitespace(tmp_path):
    # Width and height on separate lines, a scale magnitude other than 1.
    payload = struct.pack(">3f", 7.0, 8.0, 9.0)  # one bottom row... of a 3x1 image
    (tmp_path / "h.pfm").write_bytes(b"Pf\n3\n1\n2.5\n" + payload)
    assert np.array_equal(read_pfm(tmp_path / "h.pfm"), np.array([[7.0, 8.0, 9.0]], np.float32))


def test_read_depth_rejects_colour_pfm(tmp_path):
    write_pfm(tmp_path / "c.pfm", np.ones((2, 2, 3), dtype=np.float32))
    with pytest.raises(DataFileError, match=r"c\.pfm.*colour"):
        read_depth(tmp_path / "c.pfm")


def test_pfm_errors(tmp_path):
    (tmp_path / "bad_magic.pfm").write_bytes(b"P6\n2 2\n255\n" + b"\0" * 12)
    with pytest.raises(DataFileError, match=r"bad_magic\.pfm.*not a PFM"):
        read_pfm(tmp_path / "bad_magic.pfm")
    full = write_pfm(tmp_path / "t.pfm", np.ones((4, 4), dtype=np.float32)).read_bytes()
    (tmp_path / "t.pfm").write_bytes(full[:-5])
    with pytest.raises(DataFileError, match=r"t\.pfm.*truncated.*64 bytes"):
        read_pfm(tmp_path / "t.pfm")
    (tmp_path / "hdr.pfm").write_bytes(b"Pf\n4 ")
    with pytest.raises(DataFileError, match="header"):
        read_pfm(tmp_path / "hdr.pfm")
    (tmp_path / "zero.pfm").write_bytes(b"Pf\n1 1\n0\n" + b"\0" * 4)
    with pytest.raises(DataFileError, match="scale"):
        read_pfm(tmp_path / "zero.pfm")
    (tmp_path / "nan.pfm").write_bytes(b"Pf\nx 1\n-1\n" + b"\0" * 4)
    with pytest.raises(DataFileError, match="malformed"):
        read_pfm(tmp_path / "nan.pfm")


def test_write_pfm_bad_arrays(tmp_path):
    with pytest.raises(InputError, match="shape"):
        write_pfm(tmp_path / "x.pfm", np.zeros((2, 2, 2), dtype=np.float32))
    with pytest.raises(InputError, match="shape"):
        write_pfm(tmp_path / "x.pfm", np.zeros(5, dtype=np.float32))
    with pytest.raises(InputError, match="dtype"):
        write_pfm(tmp_path / "x.pfm", np.array([["a"]]))
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- atomic writes


def test_writes_are_atomic_leave_no_temp_files_and_keep_input(tmp_path):
    depth = _sparse_depth((6, 5))
    depth[1, 1] = np.nan
    before = depth.copy()
    rgb = np.random.default_rng(0).integers(0, 256, size=(6, 5, 3), dtype=np.uint8)
    rgb_before = rgb.copy()
    target_dir = tmp_path / "a" / "b"  # parents are created
    for name in ["d.png", "d.npy", "d.npz", "d.pfm"]:
        write_depth(target_dir / name, depth)
    write_depth(target_dir / "m.png", depth / 2, format="mm")
    write_pfm(target_dir / "raw.pfm", depth)
    write_image(target_dir / "rgb.png", rgb)
    write_image(target_dir / "rgb.jpg", rgb)
    names = sorted(p.name for p in target_dir.iterdir())
    assert names == sorted(
        ["d.png", "d.npy", "d.npz", "d.pfm", "m.png", "raw.pfm", "rgb.png", "rgb.jpg"]
    )
    assert np.array_equal(depth, before, equal_nan=True)
    assert np.array_equal(rgb, rgb_before)


def test_overwrite_replaces_existing_file(tmp_path):
    path = tmp_path / "d.npy"
    write_depth(path, np.ones((2, 2), dtype=np.float32))
    write_depth(path, np.full((3, 3), 2.0, dtype=np.float32))
    assert np.array_equal(read_depth(path), np.full((3, 3), 2.0, dtype=np.float32))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npy"]


def test_failed_write_leaves_no_temp_file_and_keeps_old_target(tmp_path):
    path = tmp_path / "d.png"
    write_depth(path, np.ones((2, 2), dtype=np.float32))
    old = path.read_bytes()
    with pytest.raises(InputError):
        write_depth(path, np.full((2, 2), 1000.0))
    assert path.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.png"]


def test_write_onto_directory_is_data_file_error(tmp_path):
    (tmp_path / "d.npy").mkdir()
    with pytest.raises(DataFileError, match="directory"):
        write_depth(tmp_path / "d.npy", np.ones((2, 2)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npy"]


@pytest.mark.skipif(os.name != "posix", reason="POSIX permission bits")
def test_written_files_get_umask_permissions_not_0600(tmp_path):
    old = os.umask(0o022)
    try:
        path = write_depth(tmp_path / "d.npy", np.ones((2, 2)))
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644


# --------------------------------------------------------------------------- depth errors


@pytest.mark.parametrize("name", ["none.png", "none.npy", "none.npz", "none.pfm"])
def test_missing_file(tmp_path, name):
    with pytest.raises(MissingFileError, match=name) as info:
        read_depth(tmp_path / name)
    assert isinstance(info.value, FileNotFoundError)


def test_missing_image_and_pfm(tmp_path):
    with pytest.raises(MissingFileError, match="nope.png"):
        read_image(tmp_path / "nope.png")
    with pytest.raises(MissingFileError, match="nope.pfm"):
        read_pfm(tmp_path / "nope.pfm")


@pytest.mark.parametrize("name", ["e.png", "e.npy", "e.npz", "e.pfm"])
def test_empty_file(tmp_path, name):
    (tmp_path / name).write_bytes(b"")
    with pytest.raises(DataFileError, match=rf"{name}.*empty"):
        read_depth(tmp_path / name)


def test_empty_image_file(tmp_path):
    (tmp_path / "e.jpg").write_bytes(b"")
    with pytest.raises(DataFileError, match=r"e\.jpg.*empty"):
        read_image(tmp_path / "e.jpg")


@pytest.mark.parametrize("keep", [0.5, 0.9, 40])
def test_truncated_png(tmp_path, keep):
    data = _png_bytes((np.arange(40 * 30).reshape(40, 30) * 50).astype(np.uint16))
    n = keep if isinstance(keep, int) else int(len(data) * keep)
    (tmp_path / "t.png").write_bytes(data[:n])
    with pytest.raises(DataFileError, match=r"t\.png.*decoded"):
        read_depth(tmp_path / "t.png")
    with pytest.raises(DataFileError, match=r"t\.png"):
        read_image(tmp_path / "t.png", allow_16bit=True)


def test_not_an_image(tmp_path):
    (tmp_path / "text.png").write_bytes(b"this is not a png at all")
    with pytest.raises(DataFileError, match=r"text\.png"):
        read_depth(tmp_path / "text.png")


def test_8bit_png_declared_kitti(tmp_path):
    (tmp_path / "eight.png").write_bytes(_png_bytes(np.zeros((4, 4), dtype=np.uint8)))
    with pytest.raises(DataFileError, match=r"eight\.png.*'kitti'.*uint8 with 1 channel"):
        read_depth(tmp_path / "eight.png")


def test_rgb_png_declared_mm(tmp_path):
    (tmp_path / "rgb.png").write_bytes(_png_bytes(np.zeros((4, 4, 3), dtype=np.uint16)))
    with pytest.raises(DataFileError, match=r"rgb\.png.*'mm'.*uint16 with 3 channel"):
        read_depth(tmp_path / "rgb.png", format="mm")


def test_unknown_extension(tmp_path):
    (tmp_path / "d.tiff").write_bytes(b"xx")
    with pytest.raises(DataFileError, match=r"d\.tiff.*'\.tiff'.*format="):
        read_depth(tmp_path / "d.tiff")
    with pytest.raises(DataFileError, match=r"d\.exr"):
        write_depth(tmp_path / "d.exr", np.ones((2, 2)))
    assert not (tmp_path / "d.exr").exists()


def test_unknown_format_name(tmp_path):
    with pytest.raises(InputError, match="format.*'jpeg'"):
        read_depth(tmp_path / "d.png", format="jpeg")
    with pytest.raises(InputError, match="format"):
        write_depth(tmp_path / "d.png", np.ones((2, 2)), format="tiff")


def test_npy_errors(tmp_path):
    (tmp_path / "junk.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(DataFileError, match=r"junk\.npy"):
        read_depth(tmp_path / "junk.npy")
    np.save(tmp_path / "int.npy", np.ones((2, 2), dtype=np.uint16))
    with pytest.raises(DataFileError, match=r"int\.npy.*uint16"):
        read_depth(tmp_path / "int.npy")
    np.save(tmp_path / "3d.npy", np.ones((2, 2, 3), dtype=np.float32))
    with pytest.raises(DataFileError, match=r"3d\.npy.*shape \(2, 2, 3\)"):
        read_depth(tmp_path / "3d.npy")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(DataFileError, match=r"obj\.npy"):
        read_depth(tmp_path / "obj.npy")
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(DataFileError, match=r"junk\.npz"):
        read_depth(tmp_path / "junk.npz")


def test_write_depth_bad_arrays(tmp_path):
    with pytest.raises(InputError, match="shape"):
        write_depth(tmp_path / "d.png", np.ones((2, 2, 3)))
    with pytest.raises(InputError, match="shape"):
        write_depth(tmp_path / "d.npy", np.ones(4))
    with pytest.raises(InputError, match="dtype"):
        write_depth(tmp_path / "d.npy", np.array([["a", "b"]]))
    with pytest.raises(InputError, match="dtype"):
        write_depth(tmp_path / "d.npy", np.ones((2, 2), dtype=bool))
    with pytest.raises(InputError, match="empty"):
        write_depth(tmp_path / "d.npy", np.ones((0, 3)))
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- images


def test_image_round_trip_rgb_order(tmp_path):
    rgb = np.zeros((5, 7, 3), dtype=np.uint8)
    rgb[..., 0] = 200  # red
    rgb[2, 3] = (10, 20, 30)
    path = write_image(tmp_path / "sub" / "x.png", rgb)
    back = read_image(path)
    assert back.dtype == np.uint8 and back.shape == (5, 7, 3)
    assert np.array_equal(back, rgb)
    # On disk it is a normal BGR PNG: OpenCV reads red in its last channel.
    assert cv2.imread(str(path))[0, 0].tolist() == [0, 0, 200]


def test_jpeg_round_trip_is_close(tmp_path):
    rgb = np.full((16, 16, 3), (250, 10, 10), dtype=np.uint8)
    back = read_image(write_image(tmp_path / "x.jpeg", rgb, jpeg_quality=100))
    assert back.shape == (16, 16, 3)
    assert np.abs(back.astype(int) - rgb).max() <= 8


def test_read_image_grey_and_rgba(tmp_path):
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4)
    (tmp_path / "g.png").write_bytes(_png_bytes(grey))
    out = read_image(tmp_path / "g.png")
    assert out.shape == (3, 4, 3) and all(np.array_equal(out[..., c], grey) for c in range(3))
    bgra = np.zeros((3, 4, 4), dtype=np.uint8)
    bgra[..., 0], bgra[..., 2], bgra[..., 3] = 1, 3, 7  # B=1, R=3, alpha=7
    (tmp_path / "a.png").write_bytes(_png_bytes(bgra))
    out = read_image(tmp_path / "a.png")
    assert out.shape == (3, 4, 3) and out[0, 0].tolist() == [3, 0, 1]


def test_read_image_16bit(tmp_path):
    bgr16 = np.zeros((2, 3, 3), dtype=np.uint16)
    bgr16[..., 2] = 60000
    (tmp_path / "h.png").write_bytes(_png_bytes(bgr16))
    with pytest.raises(DataFileError, match=r"h\.png.*16-bit.*allow_16bit"):
        read_image(tmp_path / "h.png")
    out = read_image(tmp_path / "h.png", allow_16bit=True)
    assert out.dtype == np.uint16 and out.shape == (2, 3, 3)
    assert out[..., 0].max() == 60000 and out[..., 2].max() == 0


def test_write_image_errors(tmp_path):
    with pytest.raises(InputError, match="dtype float"):
        write_image(tmp_path / "x.png", np.zeros((2, 2, 3)))
    with pytest.raises(InputError, match="shape"):
        write_image(tmp_path / "x.png", np.zeros((2, 2, 2), dtype=np.uint8))
    with pytest.raises(InputError, match=r"\.bmp"):
        write_image(tmp_path / "x.bmp", np.zeros((2, 2, 3), dtype=np.uint8))
    with pytest.raises(InputError, match="jpeg_quality"):
        write_image(tmp_path / "x.jpg", np.zeros((2, 2, 3), dtype=np.uint8), jpeg_quality=101)
    assert list(tmp_path.iterdir()) == []


def test_write_image_grey(tmp_path):
    grey = np.arange(6, dtype=np.uint8).reshape(2, 3) * 40
    back = read_image(write_image(tmp_path / "g.png", grey))
    assert np.array_equal(back, np.repeat(grey[:, :, None], 3, axis=2))


def test_str_paths_work(tmp_path):
    p = str(tmp_path / "s.npy")
    out = write_depth(p, np.ones((2, 2)))
    assert np.array_equal(read_depth(p), np.ones((2, 2), dtype=np.float32)) and out.name == "s.npy"


# --------------------------------------------------------------------------- properties


_depth_arrays = hnp.arrays(
    dtype=np.float32,
    shape=hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12),
    elements=st.one_of(
        st.just(0.0),
        st.floats(min_value=2.0**-14, max_value=255.99609375, width=32),
    ),
)


@settings(max_examples=60, deadline=None)
@given(depth=_depth_arrays)
def test_property_kitti_round_trip(tmp_path_factory, depth):
    path = tmp_path_factory.mktemp("kitti") / "d.png"
    back = read_depth(write_depth(path, depth))
    assert back.shape == depth.shape
    assert np.array_equal(back > 0, depth > 0)
    valid = depth > 0
    # Half a quantisation step, or up to 1/256 where a tiny depth was clipped up to 1/256.
    tol = np.where(depth < 0.5 / 256, 1 / 256, 0.5 / 256) + 1e-5
    assert np.all(np.abs(back - depth)[valid] <= tol[valid])


@settings(max_examples=60, deadline=None)
@given(
    array=hnp.arrays(
        dtype=np.float32,
        shape=st.one_of(
            hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=10),
            st.tuples(st.integers(1, 8), st.integers(1, 8), st.just(3)),
        ),
        elements=st.floats(width=32, allow_nan=True, allow_infinity=True),
    ),
    little_endian=st.booleans(),
)
def test_property_pfm_round_trip(tmp_path_factory, array, little_endian):
    path = tmp_path_factory.mktemp("pfm") / "x.pfm"
    back = read_pfm(write_pfm(path, array, little_endian=little_endian))
    assert back.shape == array.shape and back.dtype == np.float32
    assert np.array_equal(back, array, equal_nan=True)
