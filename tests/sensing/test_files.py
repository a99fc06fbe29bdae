"""PLY, PCD and RGB-D image files: round trips, other writers' files, real files, bad input."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData, PlyElement
from scipy.spatial import cKDTree

from posevox.errors import CloudError, InputError
from posevox.sensing.camera import Intrinsics, points_from_depth
from posevox.sensing.files import read_cloud, write_cloud, write_pcd, write_ply
from posevox.sensing.images import (
    read_depth_png,
    read_rgb_png,
    read_rgbd_npz,
    read_rgbd_pair,
    write_depth_png,
    write_rgb_png,
)

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
KINECT_PCD = SHARED / "real" / "kinect_pcd"
REALSENSE = SHARED / "real" / "realsense_tabletop"


def _cloud(n: int = 50, seed: int = 0, nan_every: int = 7) -> np.ndarray:
    """(n, 6) float32 with colours on the uint8 grid (so they survive 8-bit storage exactly)."""
    rng = np.random.default_rng(seed)
    P = np.empty((n, 6), np.float32)
    P[:, :3] = rng.uniform(-1.5, 1.5, (n, 3))
    P[:, 3:] = rng.integers(0, 256, (n, 3)) / np.float32(255.0)
    if nan_every:
        P[::nan_every, :3] = np.nan
    return P


def _assert_same(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_array_equal(a[:, :3], b[:, :3])  # exact, NaN in the same places
    np.testing.assert_allclose(a[:, 3:], b[:, 3:], atol=1e-7)


# ------------------------------------------------------------------------------ round trips


@pytest.mark.parametrize("text", [False, True])
def test_ply_round_trip(tmp_path: Path, text: bool) -> None:
    P = _cloud()
    write_ply(tmp_path / "a.ply", P, text=text)
    c = read_cloud(tmp_path / "a.ply")
    assert c.frame == "camera" and c.has_colour and c.shape is None
    assert c.points.dtype == np.float32 and c.points.shape == (50, 6)
    if text:  # ascii PLY prints floats; plyfile uses enough digits for float32
        np.testing.assert_allclose(c.points[:, :3], P[:, :3], rtol=1e-6)
    else:
        _assert_same(P, c.points)
    assert c.n_valid() == 50 - len(range(0, 50, 7))


def test_ply_keeps_organised_shape(tmp_path: Path) -> None:
    P = _cloud(12)
    write_ply(tmp_path / "o.ply", P, shape=(3, 4))
    assert read_cloud(tmp_path / "o.ply").shape == (3, 4)
    with pytest.raises(CloudError, match="shape"):
        write_ply(tmp_path / "bad.ply", P, shape=(5, 4))


@pytest.mark.parametrize("data", ["ascii", "binary", "binary_compressed"])
def test_pcd_round_trip(tmp_path: Path, data: str) -> None:
    P = _cloud(48)
    write_pcd(tmp_path / "a.pcd", P, data=data, shape=(6, 8))
    c = read_cloud(tmp_path / "a.pcd")
    assert c.shape == (6, 8) and c.has_colour
    if data == "ascii":
        np.testing.assert_allclose(c.points[:, :3], P[:, :3], rtol=1e-6)
        np.testing.assert_allclose(c.points[:, 3:], P[:, 3:], atol=1e-7)
    else:
        _assert_same(P, c.points)


def test_pcd_binary_packs_rgb_as_float32_the_pcl_way(tmp_path: Path) -> None:
    P = np.array([[0.1, 0.2, 0.3, 1.0, 10 / 255, 3 / 255]], np.float32)
    write_pcd(tmp_path / "one.pcd", P)
    raw = (tmp_path / "one.pcd").read_bytes()
    header, body = raw.split(b"DATA binary\n")
    assert b"FIELDS x y z rgb" in header and b"TYPE F F F F" in header
    x, y, z, rgb = struct.unpack("<fffI", body)
    assert rgb == (255 << 16) | (10 << 8) | 3
    assert (x, y, z) == tuple(np.array([0.1, 0.2, 0.3], np.float32).tolist())


def test_write_cloud_dispatches_on_suffix(tmp_path: Path) -> None:
    P = _cloud(10, nan_every=0)
    for name in ("a.ply", "a.pcd", "A.PCD"):
        write_cloud(tmp_path / name, P)
        _assert_same(P, read_cloud(tmp_path / name).points)
    with pytest.raises(CloudError, match=r"a\.xyz.*unknown point cloud file type"):
        write_cloud(tmp_path / "a.xyz", P)


# ------------------------------------------------------------------- files of other writers


def _write_plyfile(
    path: Path, fields: list[tuple[str, str]], cols: dict, text: bool = False
) -> None:
    n = len(next(iter(cols.values())))
    v = np.empty(n, dtype=fields)
    for k, arr in cols.items():
        v[k] = arr
    PlyData([PlyElement.describe(v, "vertex")], text=text).write(str(path))


def test_ply_float_colour_and_packed_rgb(tmp_path: Path) -> None:
    xyz = np.array([[0, 0, 1], [1, 2, 3]], np.float32)
    _write_plyfile(
        tmp_path / "f.ply",
        [("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "f4"), ("green", "f4"), ("blue", "f4")],
        {
            "x": xyz[:, 0],
            "y": xyz[:, 1],
            "z": xyz[:, 2],
            "red": [0.25, 1.0],
            "green": [0.5, 0.0],
            "blue": [0.75, 0.125],
        },
    )
    c = read_cloud(tmp_path / "f.ply")
    np.testing.assert_allclose(c.rgb, [[0.25, 0.5, 0.75], [1.0, 0.0, 0.125]])
    packed = np.array([(255 << 16) | (128 << 8) | 0, (1 << 16) | (2 << 8) | 3], np.uint32)
    for name, dtype, values in (("rgb", "f4", packed.view(np.float32)), ("rgba", "u4", packed)):
        _write_plyfile(
            tmp_path / f"{name}.ply",
            [("x", "f4"), ("y", "f4"), ("z", "f4"), (name, dtype)],
            {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], name: values},
        )
        c = read_cloud(tmp_path / f"{name}.ply")
        np.testing.assert_allclose(c.rgb * 255, [[255, 128, 0], [1, 2, 3]], atol=1e-4)


def test_ply_without_colour_and_with_faces(tmp_path: Path) -> None:
    v = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0)], dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    f = np.array([([0, 1, 2],)], dtype=[("vertex_indices", "i4", (3,))])
    PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(f, "face")]).write(
        str(tmp_path / "mesh.ply")
    )
    c = read_cloud(tmp_path / "mesh.ply")
    assert not c.has_colour and c.points.shape == (3, 6)
    np.testing.assert_array_equal(c.rgb, 0.5)


def _pcd_text(fields: str, size: str, type_: str, n: int, rows: list[str]) -> bytes:
    count = " ".join("1" for _ in fields.split())
    return (
        f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\n"
        f"TYPE {type_}\nCOUNT {count}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
        "DATA ascii\n" + "\n".join(rows) + "\n"
    ).encode()


def test_pcd_ascii_by_hand_float_rgb_and_rgba(tmp_path: Path) -> None:
    packed = np.array([(200 << 16) | (100 << 8) | 50], np.uint32)
    as_float = repr(float(packed.view(np.float32)[0]))  # a denormal, as PCL prints it
    (tmp_path / "f.pcd").write_bytes(
        _pcd_text(
            "x y z rgb", "4 4 4 4", "F F F F", 2, [f"0.5 -0.25 1.5 {as_float}", "nan nan nan 0"]
        )
    )
    c = read_cloud(tmp_path / "f.pcd")
    np.testing.assert_allclose(
        c.points[0], [0.5, -0.25, 1.5, 200 / 255, 100 / 255, 50 / 255], rtol=1e-6
    )
    assert np.isnan(c.points[1, :3]).all() and c.shape is None
    alpha = (255 << 24) | int(packed[0])
    (tmp_path / "a.pcd").write_bytes(
        _pcd_text("x y z rgba", "4 4 4 4", "F F F U", 1, [f"1 2 3 {alpha}"])
    )
    np.testing.assert_allclose(
        read_cloud(tmp_path / "a.pcd").rgb * 255, [[200, 100, 50]], atol=1e-4
    )


def test_pcd_with_extra_fields_and_float64(tmp_path: Path) -> None:
    rows = ["1 2 3 0.1 0.2 0.3 0.9", "4 5 6 0 0 1 0.1"]
    (tmp_path / "n.pcd").write_bytes(
        _pcd_text(
            "x y z normal_x normal_y normal_z curvature", "8 8 8 4 4 4 4", "F F F F F F F", 2, rows
        )
    )
    c = read_cloud(tmp_path / "n.pcd")
    assert not c.has_colour
    np.testing.assert_array_equal(c.xyz_m, [[1, 2, 3], [4, 5, 6]])


# ----------------------------------------------------------------------------- real files


@pytest.mark.skipif(not KINECT_PCD.is_dir(), reason="../shared/real/kinect_pcd is absent")
def test_reads_every_real_pcl_file() -> None:
    files = sorted(KINECT_PCD.glob("*.pcd"))
    assert len(files) >= 9
    for f in files:
        c = read_cloud(f)
        assert c.points.dtype == np.float32 and c.points.shape[1] == 6
        assert c.n_valid() > 500, f.name
        z = c.points[np.isfinite(c.points[:, 2]), 2]
        assert 0.2 < float(np.median(z)) < 6.0, f.name  # metres in front of a real camera
        assert (c.rgb >= 0).all() and (c.rgb <= 1).all()
        header = f.read_bytes()[:400]
        assert c.has_colour == (b" rgb" in header), f.name
        if b"WIDTH 640" in header and b"HEIGHT 480" in header:
            assert c.shape == (480, 640), f.name
    organised = read_cloud(KINECT_PCD / "table_scene_mug_stereo_textured.pcd")
    assert organised.n_valid() < organised.points.shape[0]  # NaN holes kept in the grid
    assert organised.rgb[np.isfinite(organised.points[:, 2])].std() > 0.05  # real colour


@pytest.mark.skipif(not KINECT_PCD.is_dir(), reason="../shared/real/kinect_pcd is absent")
def test_real_pcd_rewrites_exactly(tmp_path: Path) -> None:
    c = read_cloud(KINECT_PCD / "milk_color.pcd")
    write_pcd(tmp_path / "m.pcd", c.points, data="binary_compressed")
    _assert_same(c.points, read_cloud(tmp_path / "m.pcd").points)


# ------------------------------------------------------------------------------ bad input


def test_missing_and_unknown_files(tmp_path: Path) -> None:
    with pytest.raises(CloudError, match=r"nope\.ply: no such file"):
        read_cloud(tmp_path / "nope.ply")
    (tmp_path / "c.xyz").write_text("1 2 3\n")
    with pytest.raises(CloudError, match=r"c\.xyz: unknown point cloud file type"):
        read_cloud(tmp_path / "c.xyz")
    (tmp_path / "d.pcd").mkdir()
    with pytest.raises(CloudError, match=r"d\.pcd: is a folder"):
        read_cloud(tmp_path / "d.pcd")


def test_no_xyz_zero_points_all_nan(tmp_path: Path) -> None:
    (tmp_path / "noxyz.pcd").write_bytes(_pcd_text("x y intensity", "4 4 4", "F F F", 1, ["1 2 3"]))
    with pytest.raises(CloudError, match=r"noxyz\.pcd: PCD has no z field"):
        read_cloud(tmp_path / "noxyz.pcd")
    (tmp_path / "empty.pcd").write_bytes(_pcd_text("x y z", "4 4 4", "F F F", 0, []))
    with pytest.raises(CloudError, match=r"empty\.pcd: the cloud has no points"):
        read_cloud(tmp_path / "empty.pcd")
    (tmp_path / "nan.pcd").write_bytes(_pcd_text("x y z", "4 4 4", "F F F", 2, ["nan nan nan"] * 2))
    with pytest.raises(CloudError, match=r"nan\.pcd: all 2 points are NaN"):
        read_cloud(tmp_path / "nan.pcd")
    _write_plyfile(tmp_path / "noz.ply", [("x", "f4"), ("y", "f4")], {"x": [1.0], "y": [2.0]})
    with pytest.raises(CloudError, match=r"noz\.ply: the vertex element has no z"):
        read_cloud(tmp_path / "noz.ply")
    _write_plyfile(
        tmp_path / "empty.ply", [("x", "f4"), ("y", "f4"), ("z", "f4")], {"x": [], "y": [], "z": []}
    )
    with pytest.raises(CloudError, match=r"empty\.ply: the cloud has no points"):
        read_cloud(tmp_path / "empty.ply")
    nan = np.full((3, 3), np.nan, np.float32)
    write_ply(tmp_path / "nan.ply", nan)
    with pytest.raises(CloudError, match=r"nan\.ply: all 3 points are NaN"):
        read_cloud(tmp_path / "nan.ply")


def test_truncated_files_name_the_problem(tmp_path: Path) -> None:
    P = _cloud(300, nan_every=0)
    for data in ("binary", "binary_compressed"):
        write_pcd(tmp_path / "t.pcd", P, data=data)
        raw = (tmp_path / "t.pcd").read_bytes()
        (tmp_path / "t.pcd").write_bytes(raw[: len(raw) - 100])
        with pytest.raises(CloudError, match=r"t\.pcd: truncated PCD"):
            read_cloud(tmp_path / "t.pcd")
    write_ply(tmp_path / "t.ply", P)
    raw = (tmp_path / "t.ply").read_bytes()
    (tmp_path / "t.ply").write_bytes(raw[: len(raw) - 100])
    with pytest.raises(CloudError, match=r"t\.ply: not a readable PLY file"):
        read_cloud(tmp_path / "t.ply")


def test_pcd_header_faults(tmp_path: Path) -> None:
    good = _pcd_text("x y z", "4 4 4", "F F F", 1, ["1 2 3"]).decode()
    cases = {
        "points": (good.replace("POINTS 1", "POINTS 2"), "WIDTH x HEIGHT = 1 but POINTS = 2"),
        "data": (good.replace("DATA ascii", "DATA zip"), "is not ascii, binary"),
        "type": (good.replace("TYPE F F F", "TYPE F F Q"), "type Q4 is not supported"),
        "size": (good.replace("SIZE 4 4 4", "SIZE 4 4"), "disagree in length"),
        "nodata": (good.split("DATA")[0], "header ends before its DATA line"),
        "num": (good.replace("WIDTH 1", "WIDTH one"), "malformed number"),
    }
    for name, (text, msg) in cases.items():
        (tmp_path / f"{name}.pcd").write_text(text)
        with pytest.raises(CloudError, match=rf"{name}\.pcd: .*{msg}"):
            read_cloud(tmp_path / f"{name}.pcd")


def test_binary_compressed_size_bomb_is_refused(tmp_path: Path) -> None:
    header = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 100000000\n"
    header += b"HEIGHT 1\nPOINTS 100000000\nDATA binary_compressed\n"
    (tmp_path / "bomb.pcd").write_bytes(header + struct.pack("<II", 10, 1_200_000_000) + b"\0" * 10)
    with pytest.raises(CloudError, match=r"bomb\.pcd: corrupt PCD"):
        read_cloud(tmp_path / "bomb.pcd")


# ------------------------------------------------------------------------------ RGB-D images


def test_rgbd_png_round_trip(tmp_path: Path) -> None:
    intr = Intrinsics(width=8, height=6, fx=6.0, fy=6.5, cx=3.5, cy=2.5)
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    depth_m = np.round(rng.uniform(0.4, 2.0, (6, 8)), 3).astype(np.float32)
    depth_m[1, 2] = np.nan
    depth_m[0, 0] = 0.0
    write_rgb_png(tmp_path / "c.png", rgb)
    write_depth_png(tmp_path / "d.png", depth_m)
    np.testing.assert_array_equal(read_rgb_png(tmp_path / "c.png"), rgb)
    d = read_depth_png(tmp_path / "d.png")
    assert np.isnan(d[1, 2]) and np.isnan(d[0, 0])
    ok = np.isfinite(d)
    np.testing.assert_allclose(d[ok], depth_m[ok], atol=1e-6)
    c = read_rgbd_pair(tmp_path / "c.png", tmp_path / "d.png", intr, stamp_ns=5)
    assert c.shape == (6, 8) and c.stamp_ns == 5 and c.has_colour
    expect = points_from_depth(np.where(ok, depth_m, np.nan), intr, rgb)
    np.testing.assert_allclose(c.points, expect, atol=1e-5, equal_nan=True)


def test_depth_png_units_and_range(tmp_path: Path) -> None:
    write_depth_png(
        tmp_path / "d.png", np.array([[1.2345, 0.0002]], np.float32), depth_scale_m=1e-4
    )
    raw = read_depth_png(tmp_path / "d.png", depth_scale_m=1e-4)
    np.testing.assert_allclose(raw, [[1.2345, 0.0002]], atol=1e-6)
    with pytest.raises(InputError, match=r"d2\.png: depth 70\.000 m exceeds the uint16 range"):
        write_depth_png(tmp_path / "d2.png", np.array([[70.0]]))
    assert not (tmp_path / "d2.png").exists()


def test_rgbd_shape_mismatches(tmp_path: Path) -> None:
    intr = Intrinsics(width=8, height=6, fx=6.0, fy=6.0, cx=3.5, cy=2.5)
    write_rgb_png(tmp_path / "c.png", np.zeros((6, 8, 3), np.uint8))
    write_rgb_png(tmp_path / "c_small.png", np.zeros((5, 8, 3), np.uint8))
    write_depth_png(tmp_path / "d.png", np.ones((6, 8)))
    write_depth_png(tmp_path / "d_big.png", np.ones((6, 9)))
    write_depth_png(tmp_path / "d_zero.png", np.zeros((6, 8)))
    with pytest.raises(CloudError, match=r"c_small\.png: colour is 8x5 but depth"):
        read_rgbd_pair(tmp_path / "c_small.png", tmp_path / "d.png", intr)
    write_rgb_png(tmp_path / "c_big.png", np.zeros((6, 9, 3), np.uint8))
    with pytest.raises(CloudError, match=r"d_big\.png: depth is 9x6 but the intrinsics say 8x6"):
        read_rgbd_pair(tmp_path / "c_big.png", tmp_path / "d_big.png", intr)
    with pytest.raises(CloudError, match=r"d_zero\.png: no pixel has a depth return"):
        read_rgbd_pair(tmp_path / "c.png", tmp_path / "d_zero.png", intr)
    with pytest.raises(CloudError, match=r"c\.png: depth image must be single-channel uint16"):
        read_depth_png(tmp_path / "c.png")
    (tmp_path / "junk.png").write_bytes(b"\x89PNG not really")
    with pytest.raises(CloudError, match=r"junk\.png: not a readable image"):
        read_rgb_png(tmp_path / "junk.png")
    with pytest.raises(CloudError, match=r"gone\.png: no such file"):
        read_rgb_png(tmp_path / "gone.png")


def test_npz_capture(tmp_path: Path) -> None:
    rgb = np.zeros((4, 5, 3), np.uint8)
    depth = np.full((4, 5), 0.8, np.float32)
    depth[0, 0] = np.nan
    K = np.array([[5.0, 0, 2.0], [0, 5.0, 1.5], [0, 0, 1]])
    np.savez(
        tmp_path / "cap.npz", rgb=rgb, depth_m=depth, K=K, object_points_cam_m=np.zeros((2, 3))
    )
    f = read_rgbd_npz(tmp_path / "cap.npz")
    assert f.intrinsics == Intrinsics(5, 4, 5.0, 5.0, 2.0, 1.5)
    assert set(f.arrays) == {"object_points_cam_m"}
    c = f.cloud()
    assert c.shape == (4, 5) and c.n_valid() == 19
    np.savez(tmp_path / "bad.npz", rgb=rgb, K=K)
    with pytest.raises(CloudError, match=r"bad\.npz: missing array\(s\) \['depth_m'\]"):
        read_rgbd_npz(tmp_path / "bad.npz")
    (tmp_path / "trunc.npz").write_bytes((tmp_path / "cap.npz").read_bytes()[:100])
    with pytest.raises(CloudError, match=r"trunc\.npz: not a readable \.npz"):
        read_rgbd_npz(tmp_path / "trunc.npz")


@pytest.mark.skipif(not REALSENSE.is_dir(), reason="../shared/real/realsense_tabletop is absent")
def test_real_realsense_captures() -> None:
    files = sorted(REALSENSE.glob("*.npz"))
    assert len(files) == 10
    for f in files:
        frame = read_rgbd_npz(f)
        assert frame.intrinsics.width == 640 and frame.intrinsics.height == 480
        c = frame.cloud()
        assert c.shape == (480, 640) and c.n_valid() > 100_000
        obj = frame.arrays["object_points_cam_m"]
        # The segmented object was cut from the same capture: with K read the right way round,
        # its points lie on our back-projected cloud (0.1-0.2 mm median measured).
        valid = c.xyz_m[np.isfinite(c.xyz_m).all(axis=1)]
        dist, _ = cKDTree(valid).query(obj[::10])
        assert float(np.median(dist)) < 1e-3, f.name


def test_pcd_ascii_whitespace_as_pcl_reads_it(tmp_path: Path) -> None:
    rows = ["1  2\t3 ", "", "4 5 6\r"]
    (tmp_path / "ws.pcd").write_bytes(_pcd_text("x y z", "4 4 4", "F F F", 2, rows))
    np.testing.assert_array_equal(read_cloud(tmp_path / "ws.pcd").xyz_m, [[1, 2, 3], [4, 5, 6]])
